//! candle ViTs against the PyTorch references in weights/vit/ (made by
//! vit/reference/make_fixtures.py from timm, transformers, and ports of the dinov2, DUNE
//! and RADIO code). Each case: one checkpoint layout, a batch of two images, the reference
//! token sequence `[CLS/summary, registers, patches]` after the final norm.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, IndexOp, Tensor};
use vit::bench::random_checkpoint;
use vit::extract::{extract, ExtractError, ExtractRequest};
use vit::weights_file;
use vit::{map_checkpoint, Layout, PosInterp, Preprocess, VitConfig, VitEncoder, VitError};

const F32_TOLERANCE: f32 = 1e-4;

fn dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/vit")
}

fn manifest() -> serde_json::Value {
    let text =
        std::fs::read_to_string(dir().join("manifest.json")).expect("weights/vit/manifest.json");
    serde_json::from_str(&text).expect("manifest json")
}

fn case_config(case: &str) -> VitConfig {
    let m = manifest();
    let file = m[case]["config"].as_str().expect("config file");
    let text = std::fs::read_to_string(dir().join(file)).expect("config");
    serde_json::from_str(&text).expect("VitConfig json")
}

fn normalise(images01: &Tensor, cfg: &VitConfig) -> Tensor {
    let mean = Tensor::new(&cfg.mean, &Device::Cpu)
        .unwrap()
        .reshape((1, 3, 1, 1))
        .unwrap();
    let std = Tensor::new(&cfg.std, &Device::Cpu)
        .unwrap()
        .reshape((1, 3, 1, 1))
        .unwrap();
    images01
        .broadcast_sub(&mean)
        .unwrap()
        .broadcast_div(&std)
        .unwrap()
}

fn max_abs(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims(), "shapes differ");
    let a = a.to_dtype(DType::F32).unwrap();
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

/// Runs `case` with the checkpoint named by `weights_key` in the manifest; returns the max abs
/// error over features and summary tokens.
fn run_case(case: &str, weights_key: &str, dtype: DType) -> f32 {
    run_with(case, weights_key, case_config(case), dtype).0
}

/// [`run_case`] with another config; also returns the encoder's position rule.
fn run_with(case: &str, weights_key: &str, cfg: VitConfig, dtype: DType) -> (f32, String) {
    let m = manifest();
    let entry = &m[case];
    let weights = dir().join(
        entry[weights_key]
            .as_str()
            .unwrap_or_else(|| panic!("{case}: no {weights_key}")),
    );
    let enc = VitEncoder::load(cfg.clone(), &weights, dtype)
        .unwrap_or_else(|e| panic!("{case}/{weights_key}: {e}"));
    let refs = candle_core::safetensors::load(
        dir().join(entry["reference"].as_str().unwrap()),
        &Device::Cpu,
    )
    .unwrap();
    let images = refs["images01"].to_dtype(DType::F32).unwrap();
    let expected = &refs["tokens"];
    let out = enc.forward(&normalise(&images, enc.config())).unwrap();

    let n_cls = cfg.num_cls_tokens;
    let n_prefix = entry["num_prefix_tokens"].as_u64().unwrap() as usize;
    assert_eq!(n_prefix, cfg.num_prefix_tokens(), "{case}: prefix count");
    let total = expected.dim(1).unwrap();
    let (gh, gw) = out.grid;
    assert_eq!(gh * gw, total - n_prefix, "{case}: patch count");
    let want_features = Tensor::cat(
        &[
            expected.i((.., n_prefix..)).unwrap(),
            expected.i((.., n_cls..n_prefix)).unwrap(),
        ],
        1,
    )
    .unwrap();
    let want_summary = expected.i((.., ..n_cls)).unwrap();
    let err = max_abs(&out.features, &want_features).max(max_abs(&out.summary, &want_summary));
    eprintln!(
        "{case} [{weights_key}, {dtype:?}, layout {}, positions {}]: max abs error {err:.3e}",
        enc.layout(),
        enc.pos_rule()
    );
    (err, enc.pos_rule())
}

fn assert_f32(case: &str, key: &str) {
    let err = run_case(case, key, DType::F32);
    assert!(
        err < F32_TOLERANCE,
        "{case}/{key}: max abs error {err:e} >= {F32_TOLERANCE:e}"
    );
}

#[test]
fn dinov2_facebookresearch_names_offset_semantics() {
    assert_f32("dinov2", "weights");
}

#[test]
fn dinov2_from_pth() {
    assert_f32("dinov2", "weights_pth");
}

#[test]
fn dinov2_timm_forward() {
    assert_f32("dinov2_timm", "weights");
}

#[test]
fn dinov2_transformers_hub_and_v5_names() {
    assert_f32("dinov2_hf", "weights");
    assert_f32("dinov2_hf", "weights_v5");
}

#[test]
fn dinov2_registers_all_layouts() {
    assert_f32("dinov2_reg", "weights");
    assert_f32("dinov2_reg", "weights_timm");
    assert_f32("dinov2_reg", "weights_hf");
}

#[test]
fn interpolation_semantics_are_distinguished() {
    // The three no-register references differ only in how the 5x5 grid becomes 4x6; running
    // one with another's setting must fail the tolerance, or the tests above prove nothing.
    let m = manifest();
    let weights = dir().join(m["dinov2"]["weights"].as_str().unwrap());
    let refs = candle_core::safetensors::load(
        dir().join(m["dinov2_hf"]["reference"].as_str().unwrap()),
        &Device::Cpu,
    )
    .unwrap();
    let cfg = case_config("dinov2"); // offset 0.1, no antialias: not transformers' semantics
    let enc = VitEncoder::load(cfg, &weights, DType::F32).unwrap();
    let images = refs["images01"].to_dtype(DType::F32).unwrap();
    let out = enc.forward(&normalise(&images, enc.config())).unwrap();
    let want = refs["tokens"].i((.., 1..)).unwrap();
    let err = max_abs(&out.features, &want);
    assert!(
        err > 1e-3,
        "offset and size semantics should differ, got {err:e}"
    );
}

/// The cases at the published grids (a 37 x 37 table read by a 16 x 16 grid, as 224 px does
/// with a 518 px checkpoint), whose config leaves the rule to the layout: each checkpoint,
/// the rule its layout must select, and whose rule that is.
const GRID37: &[(&str, &str, PosInterp, &str)] = &[
    ("dinov2_g37", "weights", HUB_OFFSET, "torch.hub dinov2"),
    ("dinov2_timm_g37", "weights", SIZE_AA, "timm"),
    ("dinov2_hf_g37", "weights", SIZE, "transformers Dinov2Model"),
    (
        "dinov2_hf_g37",
        "weights_v5",
        SIZE,
        "transformers Dinov2Model",
    ),
    (
        "dinov2_reg_g37",
        "weights",
        SIZE_AA,
        "torch.hub dinov2 _reg",
    ),
    ("dinov2_reg_g37", "weights_timm", SIZE_AA, "timm"),
    (
        "dinov2_reg_g37",
        "weights_hf",
        SIZE_AA,
        "transformers Dinov2WithRegistersModel",
    ),
    ("dune_g37", "weights", HUB_OFFSET, "DUNE"),
    ("vc1_g37", "weights", SIZE, "VC-1"),
];

const HUB_OFFSET: PosInterp = PosInterp::Bicubic {
    antialias: false,
    offset: 0.1,
};
const SIZE: PosInterp = PosInterp::Bicubic {
    antialias: false,
    offset: 0.0,
};
const SIZE_AA: PosInterp = PosInterp::Bicubic {
    antialias: true,
    offset: 0.0,
};

#[test]
fn position_rule_follows_the_layout_at_the_published_grid() {
    for &(case, key, rule, source) in GRID37 {
        let cfg = case_config(case);
        assert_eq!(cfg.pos_interp, PosInterp::FromLayout, "{case}");
        let (err, got) = run_with(case, key, cfg, DType::F32);
        assert!(
            got.starts_with(&format!("{rule} ({source}")),
            "{case}/{key}: rule {got}, expected {rule} ({source}'s)"
        );
        assert!(
            err < F32_TOLERANCE,
            "{case}/{key}: max abs error {err:e} >= {F32_TOLERANCE:e}"
        );
    }
}

#[test]
fn another_layouts_rule_fails_at_the_published_grid() {
    // The three rules differ by far more than the tolerance at 37 -> 16, so the test above
    // fails for a checkpoint read with any other layout's rule.
    for &(case, key, right, _) in GRID37 {
        for wrong in [HUB_OFFSET, SIZE, SIZE_AA] {
            if wrong == right {
                continue;
            }
            let cfg = VitConfig {
                pos_interp: wrong,
                ..case_config(case)
            };
            let (err, _) = run_with(case, key, cfg, DType::F32);
            assert!(err > 1e-2, "{case}/{key} with {wrong}: only {err:e} off");
        }
    }
}

#[test]
fn presets_leave_the_position_rule_to_the_layout() {
    for name in [
        "dinov2-vits14",
        "dinov2-vitb14-reg",
        "dune-vitb14",
        "vc1-vitb16",
    ] {
        let cfg = vit::preset(name).unwrap();
        assert_eq!(cfg.pos_interp, PosInterp::FromLayout, "{name}");
    }
}

#[test]
fn layer_norm_eps_is_visible_on_near_constant_rows() {
    // The tokens entering the first block have variance ~1e-6 (shrunk patch embedding), so
    // each family's eps decides the first norm's scale; the presets must use the fixture's.
    for (case, preset, wrong) in [
        ("dinov2_eps", "dinov2-vitb14", 1e-5),
        ("dinov3_eps", "dinov3-vitb16", 1e-6),
    ] {
        assert_f32(case, "weights");
        let cfg = case_config(case);
        assert_eq!(
            vit::preset(preset).unwrap().layer_norm_eps,
            cfg.layer_norm_eps,
            "{preset}"
        );
        let cfg = VitConfig {
            layer_norm_eps: wrong,
            ..cfg
        };
        let (err, _) = run_with(case, "weights", cfg, DType::F32);
        assert!(err > 1e-2, "{case} with eps {wrong}: only {err:e} off");
    }
}

#[test]
fn dune_full_checkpoint_safetensors_and_pth() {
    assert_f32("dune", "weights");
    assert_f32("dune", "weights_pth");
}

#[test]
fn vc1_timm_mae_layout() {
    assert_f32("vc1", "weights");
    assert_f32("vc1", "weights_pth");
    assert_f32("vc1_resized", "weights");
}

#[test]
fn dinov3_transformers_and_original_layouts() {
    assert_f32("dinov3", "weights");
    assert_f32("dinov3", "weights_v5");
    // The original layout stores a non-zero key bias that `bias_mask` must cancel.
    assert_f32("dinov3", "weights_pth");
}

#[test]
fn radio_cpe_summary_registers_and_conditioner() {
    assert_f32("radio", "weights");
    assert_f32("radio", "weights_pth");
}

#[test]
fn radio_torch_hub_layout_with_feature_normalizer() {
    // `base_model.*` names, teacher heads skipped, FeatureNormalizer on the patches only.
    assert_f32("radio_hub", "weights");
    assert_f32("radio_hub", "weights_pth");
}

#[test]
fn each_fixture_is_read_as_its_layout() {
    let cases = [
        ("dinov2", "weights", Layout::FacebookResearch),
        ("dinov2", "weights_pth", Layout::FacebookResearch),
        ("dinov2_timm", "weights", Layout::FacebookResearchOrTimm),
        ("dinov2_hf", "weights", Layout::TransformersDinov2),
        ("dinov2_hf", "weights_v5", Layout::Transformers5Dinov2),
        ("dinov2_reg", "weights", Layout::FacebookResearch),
        ("dinov2_reg", "weights_timm", Layout::Timm),
        ("dinov2_reg", "weights_hf", Layout::TransformersDinov2),
        ("dune", "weights", Layout::FacebookResearch),
        ("vc1", "weights", Layout::TimmMae),
        ("dinov3", "weights", Layout::TransformersDinov3),
        ("dinov3", "weights_v5", Layout::Transformers5Dinov3),
        ("dinov3", "weights_pth", Layout::FacebookResearch),
        ("radio", "weights", Layout::Radio),
        ("radio_hub", "weights_pth", Layout::Radio),
    ];
    let m = manifest();
    for (case, key, layout) in cases {
        let weights = dir().join(m[case][key].as_str().unwrap());
        let enc = VitEncoder::load(case_config(case), &weights, DType::F32)
            .unwrap_or_else(|e| panic!("{case}/{key}: {e}"));
        assert_eq!(enc.layout(), layout, "{case}/{key}");
    }
}

#[test]
fn half_precision_mode_stays_close() {
    for case in ["dinov2_reg", "dinov3", "radio"] {
        let err = run_case(case, "weights", DType::F16);
        assert!(err < 5e-2, "{case} f16: max abs error {err:e}");
    }
}

fn dinov2_map() -> (VitConfig, weights_file::TensorMap) {
    let m = manifest();
    let map = weights_file::load(&dir().join(m["dinov2"]["weights"].as_str().unwrap())).unwrap();
    (case_config("dinov2"), map)
}

/// What mapping the DINOv2 fixture says under its config changed by `change`, which must
/// make it fail.
fn refusal_under(change: impl FnOnce(&mut VitConfig)) -> String {
    let (mut cfg, map) = dinov2_map();
    change(&mut cfg);
    match map_checkpoint(map, &cfg) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("the changed config was accepted"),
    }
}

#[test]
fn unknown_keys_are_named() {
    let (cfg, mut map) = dinov2_map();
    map.insert(
        "blocks.0.attn.q_norm.weight".into(),
        Tensor::zeros(32, DType::F32, &Device::Cpu).unwrap(),
    );
    match map_checkpoint(map, &cfg) {
        Err(VitError::UnknownKeys { keys, .. }) => {
            assert_eq!(keys, vec!["blocks.0.attn.q_norm.weight".to_string()])
        }
        Err(e) => panic!("wrong error: {e}"),
        Ok(_) => panic!("an unknown key was accepted"),
    }
}

#[test]
fn missing_keys_are_named() {
    let (cfg, mut map) = dinov2_map();
    map.remove("blocks.1.mlp.fc2.bias");
    map.remove("norm.weight");
    match map_checkpoint(map, &cfg) {
        Err(e @ VitError::MissingKeys { .. }) => {
            let msg = e.to_string();
            assert!(
                msg.contains("blocks.1.mlp.fc2.bias") && msg.contains("norm.weight"),
                "{msg}"
            );
        }
        Err(e) => panic!("wrong error: {e}"),
        Ok(_) => panic!("missing keys were accepted"),
    }
    // A deeper config than the checkpoint: the absent block's keys are listed.
    let msg = refusal_under(|cfg| cfg.depth = 3);
    assert!(msg.contains("blocks.2.attn.qkv.weight"), "{msg}");
}

#[test]
fn shape_mismatch_names_the_tensor() {
    let msg = refusal_under(|cfg| cfg.patch_size = 16);
    assert!(
        msg.contains("patch_embed.proj.weight") && msg.contains("[32, 3, 14, 14]"),
        "{msg}"
    );
}

fn preprocess_refs() -> (PathBuf, std::collections::HashMap<String, Tensor>) {
    let m = manifest();
    let p = &m["preprocess"];
    let refs =
        candle_core::safetensors::load(dir().join(p["reference"].as_str().unwrap()), &Device::Cpu)
            .unwrap();
    (dir().join(p["image"].as_str().unwrap()), refs)
}

#[test]
fn preprocessing_matches_torch_letterbox() {
    let (image, refs) = preprocess_refs();
    let img = image::open(&image).unwrap().to_rgb8();
    let (w, h) = img.dimensions();
    assert_eq!((w, h), (160, 120));
    let cfg = vit::preset("dinov2-vitb14").unwrap();
    for (name, size) in [
        ("square_56", [56, 56]),
        ("wide_48x80", [48, 80]),
        ("tall_84x56", [84, 56]),
    ] {
        let pre = Preprocess {
            size,
            mean: cfg.mean,
            std: cfg.std,
        };
        let got = pre.apply(img.as_raw(), h as usize, w as usize).unwrap();
        let got = Tensor::from_vec(got, (3, size[0], size[1]), &Device::Cpu).unwrap();
        let err = max_abs(&got, &refs[name]);
        eprintln!("preprocess {name}: max abs error {err:.3e}");
        assert!(err < 3e-5, "{name}: {err:e}");
    }
}

/// `extract` of `input` with `encoder` and the manifest's weights and config `fixture`, one
/// image a batch, in f32, to `output`.
fn extract_request(encoder: &str, fixture: &str, input: &Path, output: PathBuf) -> ExtractRequest {
    let m = manifest();
    ExtractRequest {
        encoder: encoder.into(),
        weights: dir().join(m[fixture]["weights"].as_str().unwrap()),
        config: Some(dir().join(m[fixture]["config"].as_str().unwrap())),
        inputs: vec![input.to_path_buf()],
        output,
        batch_size: 1,
        half: false,
    }
}

#[test]
fn extract_writes_features_and_lists_unreadable_images() {
    let (image, _) = preprocess_refs();
    let tmp = std::env::temp_dir().join(format!("vit_extract_{}", std::process::id()));
    let inputs = tmp.join("frames");
    std::fs::create_dir_all(inputs.join("sub")).unwrap();
    std::fs::copy(&image, inputs.join("a.png")).unwrap();
    std::fs::copy(&image, inputs.join("sub/b.png")).unwrap();
    std::fs::write(inputs.join("broken.jpg"), b"not a jpeg").unwrap();
    std::fs::write(inputs.join("notes.txt"), b"ignored: not an image").unwrap();
    let args = ExtractRequest {
        batch_size: 2,
        ..extract_request(
            "dinov2-tiny",
            "dinov2_reg",
            &inputs,
            tmp.join("features.safetensors"),
        )
    };
    match extract(&args, |_| {}) {
        Err(ExtractError::UnreadableImages {
            written, failures, ..
        }) => {
            assert_eq!(written, 2);
            assert_eq!(failures.len(), 1);
            assert!(failures[0].0.ends_with("broken.jpg"), "{:?}", failures[0]);
        }
        Err(e) => panic!("wrong error: {e}"),
        Ok(_) => panic!("the broken image was not reported"),
    }
    let out = candle_core::safetensors::load(&args.output, &Device::Cpu).unwrap();
    // 56 x 84 input, patch 14: 4 x 6 patches + 4 registers; one CLS.
    assert_eq!(out["features"].dims(), &[2, 28, 32]);
    assert_eq!(out["summary"].dims(), &[2, 1, 32]);

    // The same frame, preprocessed and encoded directly, gives the same features.
    let cfg = case_config("dinov2_reg");
    let enc = VitEncoder::load(cfg.clone(), &args.weights, DType::F32).unwrap();
    let img = image::open(&image).unwrap().to_rgb8();
    let pre = Preprocess {
        size: cfg.input_size,
        mean: cfg.mean,
        std: cfg.std,
    };
    let px = pre.apply(img.as_raw(), 120, 160).unwrap();
    let x = Tensor::from_vec(px, (1, 3, 56, 84), &Device::Cpu).unwrap();
    let direct = enc.forward(&x).unwrap().features;
    assert!(max_abs(&out["features"].i(0..1).unwrap(), &direct) < 1e-5);
    assert!(max_abs(&out["features"].i(1..2).unwrap(), &direct) < 1e-5);

    let bytes = std::fs::read(&args.output).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = meta.metadata().clone().unwrap();
    assert!(meta["failed"].contains("broken.jpg"), "{meta:?}");
    assert!(meta["images"].contains("a.png") && meta["images"].contains("b.png"));
    assert_eq!(meta["num_patches"], "24");
    std::fs::remove_dir_all(&tmp).ok();
}

#[test]
fn published_presets_run_at_paper_resolution() {
    // ViT-S/14 with a 37 x 37 position grid (518 px training) at 224: dinov2's offset
    // interpolation (16.1 / 37) and the antialiased one (registers) both land on 16 x 16.
    for name in ["dinov2-vits14", "dinov2-vits14-reg"] {
        let mut cfg = vit::preset(name).unwrap();
        cfg.depth = 1; // one block is enough to check shapes and the position path
        let params = map_checkpoint(random_checkpoint(&cfg).unwrap(), &cfg).unwrap();
        let enc = VitEncoder::from_params(cfg.clone(), params, DType::F32).unwrap();
        let x = Tensor::randn(0f32, 1f32, (1, 3, 224, 224), &Device::Cpu).unwrap();
        let out = enc.forward(&x).unwrap();
        assert_eq!(out.grid, (16, 16), "{name}");
        assert_eq!(
            out.features.dims(),
            &[1, 256 + cfg.num_registers, 384],
            "{name}"
        );
        assert_eq!(out.summary.dims(), &[1, 1, 384], "{name}");
    }
}

#[test]
fn extract_half_precision_writes_f16() {
    let (image, _) = preprocess_refs();
    let tmp = std::env::temp_dir().join(format!("vit_extract_half_{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();
    let mut args = extract_request("dinov3-tiny", "dinov3", &image, tmp.join("f32.safetensors"));
    extract(&args, |_| {}).unwrap();
    args.half = true;
    args.output = tmp.join("f16.safetensors");
    extract(&args, |_| {}).unwrap();
    let full = candle_core::safetensors::load(tmp.join("f32.safetensors"), &Device::Cpu).unwrap();
    let half = candle_core::safetensors::load(tmp.join("f16.safetensors"), &Device::Cpu).unwrap();
    assert_eq!(full["features"].dtype(), DType::F32);
    assert_eq!(half["features"].dtype(), DType::F16);
    // 48 x 80 input, patch 16: 3 x 5 patches + 4 storage tokens.
    assert_eq!(half["features"].dims(), &[1, 19, 32]);
    let err = max_abs(&half["features"], &full["features"]);
    assert!(err < 5e-2, "f16 vs f32 features: {err:e}");
    std::fs::remove_dir_all(&tmp).ok();
}
