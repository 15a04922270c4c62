//! `policy-tools maps` and `attention_maps`: known synthetic cases whose peak must land in a
//! known patch of the PNG, file counts and picture sizes, the three sources (images through
//! the encoder, a features file, a bridge log), CAP's head-averaged map against a direct
//! softmax, and clear errors (exit status 2) for inputs that cannot be drawn.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use attention_maps::render::{colormap, LEGEND_HEIGHT};
use attention_maps::sources::{self, Payload};
use attention_maps::{self as maps, Layout, MapKind, MapsError};
use checkpoint_import::model_config::ModelSpec;
use common::cli::{assert_bad_input, extract_cmd, repo, stderr, tools};
use firmware_bridge::host::LinkHost;
use firmware_bridge::ModelId;
use half::f16;
use image::{Rgb, RgbImage};
use policy_core::blob::{expected_tensors, write, Dtype, TensorData, TensorId};
use policy_core::{Activation, AlignedBuf, AttentionScore, Config, Features, Model, Projector};
use test_support::Rng;

fn tmp(name: &str) -> PathBuf {
    common::tmp("policy-tools-maps", name)
}

/// `maps --blob BLOB`: the source and the rest still to add.
fn maps_cmd(blob: &Path) -> Command {
    let mut c = tools();
    c.args(["maps", "--blob"]).arg(blob);
    c
}

/// The maps of the synthetic cases' features file over `picture`, with `flags` beside the grid.
fn maps_of_features(
    blob: &Path,
    features: &Path,
    flags: &[&str],
    picture: &Path,
    out: &Path,
) -> Output {
    maps_cmd(blob)
        .arg("--features")
        .arg(features)
        .args(["--grid", "4x6", "--registers", "2"])
        .args(flags)
        .arg(picture)
        .arg("-o")
        .arg(out)
        .output()
        .unwrap()
}

/// The maps of `images` through the repository's small DINOv2 under the ViT-S/14 preset.
fn maps_through_encoder(blob: &Path, images: &[&Path], out: &Path) -> Output {
    maps_cmd(blob)
        .args(["--encoder", "dinov2-vits14", "--config"])
        .arg(repo("weights/vit/dinov2_config.json"))
        .arg("--weights")
        .arg(repo("weights/vit/dinov2.safetensors"))
        .args(images)
        .arg("-o")
        .arg(out)
        .output()
        .unwrap()
}

/// Grid of the synthetic cases: 4 x 6 patches then 2 registers, 32-wide tokens.
const ROWS: usize = 4;
const COLS: usize = 6;
const REGISTERS: usize = 2;
const TOKENS: usize = ROWS * COLS + REGISTERS;
const E: usize = 32;

fn config(projector: Projector, tokens: usize) -> Config {
    Config {
        projector,
        tokens,
        embed_dim: E,
        visual_dim: 16,
        odom_dim: 8,
        num_actions: 28,
        action_embed_dim: 4,
        goal_dim: 8,
        hidden_size: 16,
        num_layers: 1,
        activation: Activation::Relu,
        has_value_head: false,
        reset_radius: 2.0,
    }
}

/// [`config`] of a dot-score PAP with `queries` readouts.
fn pap_dot_config(queries: usize, tokens: usize) -> Config {
    config(
        Projector::PureAttention {
            queries,
            score: AttentionScore::Dot,
        },
        tokens,
    )
}

/// A blob for `c` with small random weights, except the tensors given in `set`.
fn blob(c: &Config, set: &[(TensorId, Vec<f32>)]) -> Vec<u8> {
    let mut rng = Rng::new(7);
    let actions = ModelSpec::paper_actions();
    let tensors: Vec<(TensorId, TensorData)> = expected_tensors(c)
        .as_slice()
        .iter()
        .map(|s| {
            let n = s.rows * s.cols;
            let given = set
                .iter()
                .find(|(id, _)| *id == s.id)
                .map(|(_, v)| v.clone());
            let values: Vec<f32> = match given {
                Some(v) => v,
                None if s.id == TensorId::ACTIONS => actions.iter().flatten().copied().collect(),
                None => (0..n).map(|_| 0.1 * rng.uniform()).collect(),
            };
            assert_eq!(values.len(), n, "{:?}", s.id);
            let data = match s.dtype {
                Dtype::F32 => TensorData::F32 {
                    rows: s.rows,
                    cols: s.cols,
                    values,
                },
                // (No tensor's default dtype is int8.)
                Dtype::F16 | Dtype::I8 | Dtype::I8Q => TensorData::F16 {
                    rows: s.rows,
                    cols: s.cols,
                    values: values.into_iter().map(f16::from_f32).collect(),
                },
            };
            (s.id, data)
        })
        .collect();
    write(c, &tensors).unwrap()
}

/// [`blob`] of `c` with every weight random, written to the temp file `name`.
fn blob_file(c: &Config, name: &str) -> PathBuf {
    let path = tmp(name);
    std::fs::write(&path, blob(c, &[])).unwrap();
    path
}

fn one_hot(i: usize, scale: f32) -> Vec<f32> {
    let mut v = vec![0.0; E];
    v[i] = scale;
    v
}

/// Token p holds 1 on channel p % E (patches) and a little noise; the registers are 0.5 on
/// every channel.
fn frame() -> Vec<f32> {
    let mut rng = Rng::new(3);
    (0..TOKENS)
        .flat_map(|p| {
            let mut t: Vec<f32> = (0..E).map(|_| 0.01 * rng.uniform()).collect();
            if p < ROWS * COLS {
                t[p % E] += 1.0;
            } else {
                t.iter_mut().for_each(|x| *x += 0.5);
            }
            t
        })
        .collect()
}

/// PAP K = 2: query 0 aligned with patch (2, 3) = token 15, query 1 with patch (0, 5) = 5.
const TARGETS: [usize; 2] = [15, 5];

fn pap_blob() -> Vec<u8> {
    let c = pap_dot_config(2, TOKENS);
    let scores: Vec<f32> = TARGETS.iter().flat_map(|&t| one_hot(t, 12.0)).collect();
    blob(&c, &[(TensorId::SCORE_VECTORS, scores)])
}

fn write_features(path: &Path, frames: &[Vec<f32>], meta: Option<Vec<(&str, &str)>>) {
    let bytes: Vec<u8> = frames
        .iter()
        .flatten()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let view = safetensors::tensor::TensorView::new(
        safetensors::Dtype::F32,
        vec![frames.len(), TOKENS, E],
        &bytes,
    )
    .unwrap();
    let meta = meta.map(|m| {
        m.into_iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    });
    safetensors::tensor::serialize_to_file(vec![("features", view)], meta, path).unwrap();
}

fn save_png(img: &RgbImage, path: &Path) {
    img.save_with_format(path, image::ImageFormat::Png).unwrap();
}

/// Pixels of the picture part (above the legend) equal to `colour`, as (x, y).
fn pixels_of(img: &RgbImage, colour: [u8; 3]) -> Vec<(u32, u32)> {
    let h = img.height() - LEGEND_HEIGHT;
    img.enumerate_pixels()
        .filter(|(_, y, p)| *y < h && p.0 == colour)
        .map(|(x, y, _)| (x, y))
        .collect()
}

/// The cell (row, col) a pixel of a `w x h` picture with the synthetic grid falls in.
fn cell_of((x, y): (u32, u32), w: u32, h: u32) -> (usize, usize) {
    (
        y as usize * ROWS / h as usize,
        x as usize * COLS / w as usize,
    )
}

#[test]
fn pap_peak_is_in_the_aligned_patch_of_the_png() {
    let blob_path = tmp("pap_peak.blob");
    std::fs::write(&blob_path, pap_blob()).unwrap();
    let feats = tmp("pap_peak.safetensors");
    write_features(&feats, &[frame()], None);
    // 60 x 40 grey picture: 10 x 10 pixels per cell.
    let bg = tmp("grey_60x40.png");
    save_png(&RgbImage::from_pixel(60, 40, Rgb([128; 3])), &bg);

    // Opaque colour: a pixel of the top colour is a patch at the map's maximum.
    let out = tmp("pap_peak_opaque");
    let o = maps_of_features(
        &blob_path,
        &feats,
        &["--scale", "1", "--alpha", "1"],
        &bg,
        &out,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    for (k, &target) in TARGETS.iter().enumerate() {
        let img = image::open(out.join(format!("frame0000_map{}.png", k + 1)))
            .unwrap()
            .to_rgb8();
        assert_eq!(img.dimensions(), (60, 40 + LEGEND_HEIGHT));
        let hot = pixels_of(&img, colormap(1.0));
        // Exactly the target cell, all of it.
        assert_eq!(hot.len(), 100, "map {k}");
        for px in hot {
            assert_eq!(
                cell_of(px, 60, 40),
                (target / COLS, target % COLS),
                "map {k}"
            );
        }
    }

    // Blended over the picture (default alpha, bilinear): the hottest pixel region still lies
    // within the target cell.
    let out = tmp("pap_peak_blend");
    let o = maps_of_features(&blob_path, &feats, &["--scale", "3", "--smooth"], &bg, &out);
    assert!(o.status.success(), "{}", stderr(&o));
    let img = image::open(out.join("frame0000_map1.png"))
        .unwrap()
        .to_rgb8();
    assert_eq!(img.dimensions(), (180, 120 + LEGEND_HEIGHT));
    // Viridis' hot end is yellow: high red + green, low blue.
    let heat = |p: &Rgb<u8>| p.0[0] as i32 + p.0[1] as i32 - 2 * p.0[2] as i32;
    let best = img
        .enumerate_pixels()
        .filter(|(_, y, _)| *y < 120)
        .map(|(_, _, p)| heat(p))
        .max()
        .unwrap();
    let hottest: Vec<(u32, u32)> = img
        .enumerate_pixels()
        .filter(|(_, y, p)| *y < 120 && heat(p) >= best - 2)
        .map(|(x, y, _)| (x, y))
        .collect();
    assert!(!hottest.is_empty());
    for px in hottest {
        assert_eq!(cell_of(px, 180, 120), (2, 3), "pixel {px:?}");
    }
    // The caption names the peak and lists the registers.
    let caption = std::fs::read_to_string(out.join("frame0000.txt")).unwrap();
    assert!(
        caption.contains("map 1:") && caption.contains("at row 2 col 3 (token 15)"),
        "{caption}"
    );
    assert!(
        caption.contains("map 2:") && caption.contains("at row 0 col 5 (token 5)"),
        "{caption}"
    );
    assert!(
        caption.contains("2 register tokens (not drawn"),
        "{caption}"
    );
}

#[test]
fn library_maps_are_policy_cores_bottleneck() {
    let aligned = AlignedBuf::from_bytes(&pap_blob());
    let model = Model::from_bytes(aligned.as_bytes()).unwrap();
    let f = frame();
    let maps = maps::maps_from_features(&model, Features::F32(&f)).unwrap();
    assert_eq!(maps.kind, MapKind::PapSoftmax);
    assert_eq!(maps.count(), 2);
    let mut scratch = vec![0.0; model.requirements().scratch_f32];
    let projected = model.project(&mut scratch, Features::F32(&f)).unwrap();
    assert_eq!(
        maps.values,
        projected.bottleneck(),
        "not policy-core's numbers"
    );
    for (k, &t) in TARGETS.iter().enumerate() {
        let m = maps.map(k);
        let arg = (0..TOKENS).max_by(|&a, &b| m[a].total_cmp(&m[b])).unwrap();
        assert_eq!(arg, t);
        assert!((m.iter().sum::<f32>() - 1.0).abs() < 1e-5);
    }
}

#[test]
fn images_through_the_encoder_give_k_maps_and_a_sheet_each() {
    // The tiny DINOv2 fixture: 56 x 84 input, patch 14 -> 4 x 6 grid, no registers, E = 32.
    let c = pap_dot_config(3, 24);
    let blob_path = blob_file(&c, "enc.blob");
    let a = tmp("a.png");
    let b = tmp("b.png");
    std::fs::copy(repo("weights/vit/camera_160x120.png"), &a).unwrap();
    std::fs::copy(repo("weights/vit/camera_160x120.png"), &b).unwrap();
    let out = tmp("enc_maps");
    let _ = std::fs::remove_dir_all(&out);
    let o = maps_through_encoder(&blob_path, &[&a, &b], &out);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut names: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    let expected: Vec<String> = ["a", "b"]
        .iter()
        .flat_map(|s| {
            [
                format!("{s}.txt"),
                format!("{s}_map1.png"),
                format!("{s}_map2.png"),
                format!("{s}_map3.png"),
                format!("{s}_sheet.png"),
            ]
        })
        .collect();
    assert_eq!(names, expected);
    // 160 x 120 letterboxed into 84 x 56 (75 x 56 at left 4), drawn at 160/75 x 2 per pixel:
    // 358 x 240, plus the legend.
    let map = image::open(out.join("a_map1.png")).unwrap().to_rgb8();
    assert_eq!(map.dimensions(), (358, 240 + LEGEND_HEIGHT));
    let sheet = image::open(out.join("a_sheet.png")).unwrap().to_rgb8();
    assert_eq!(
        sheet.dimensions(),
        (3 * 358 + 4 * 4, 240 + LEGEND_HEIGHT + 8)
    );
    let caption = std::fs::read_to_string(out.join("a.txt")).unwrap();
    assert!(caption.contains("letterboxed"), "{caption}");
}

#[test]
fn unreadable_image_and_sap_blob_are_clear_errors() {
    let c = pap_dot_config(1, 24);
    let blob_path = blob_file(&c, "err.blob");
    let bad = tmp("not_an_image.png");
    std::fs::write(&bad, b"this is text").unwrap();
    let run = |blob: &Path, image: &Path| maps_through_encoder(blob, &[image], &tmp("err_out"));
    let o = run(&blob_path, &bad);
    assert_bad_input(&o, "not_an_image.png");
    let lib = sources::from_images(
        vit::load("x", Some(&repo("weights/vit/dinov2_config.json"))).unwrap(),
        &repo("weights/vit/dinov2.safetensors"),
        false,
        std::slice::from_ref(&bad),
        1,
    );
    assert!(matches!(lib, Err(MapsError::Image { .. })));

    let sap = config(
        Projector::SelfAttention {
            qk_dim: 4,
            value_dim: 2,
        },
        24,
    );
    let sap_path = tmp("sap.blob");
    let sap_bytes = blob(&sap, &[]);
    std::fs::write(&sap_path, &sap_bytes).unwrap();
    let o = run(&sap_path, &repo("weights/vit/camera_160x120.png"));
    assert_bad_input(&o, "sap: it has no per-patch map");
    let aligned = AlignedBuf::from_bytes(&sap_bytes);
    let model = Model::from_bytes(aligned.as_bytes()).unwrap();
    assert!(matches!(
        MapKind::of(&model),
        Err(MapsError::NoMaps { projector: "sap" })
    ));
    let f = vec![0.1f32; 24 * E];
    assert!(maps::maps_from_features(&model, Features::F32(&f)).is_err());

    // A features file of the wrong width, and no source at all: exit 2 too.
    let feats = tmp("wrong.safetensors");
    write_features(&feats, &[frame()], None);
    let o = maps_cmd(&blob_path)
        .arg("--features")
        .arg(&feats)
        .arg("-o")
        .arg(tmp("err_out2"))
        .output()
        .unwrap();
    assert_bad_input(&o, "26 tokens x 32; the blob expects 24 x 32");
    let o = maps_cmd(&blob_path)
        .arg("-o")
        .arg(tmp("err_out3"))
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn layout_rules() {
    assert_eq!(
        Layout::new(68, None, 4).unwrap(),
        Layout {
            rows: 8,
            cols: 8,
            patches: 64,
            registers: 4
        }
    );
    // 60 patches are not square: a grid must be given; 8x8 with a partial last row is fine.
    assert!(Layout::new(64, None, 4).is_err());
    let l = Layout::new(64, Some((8, 8)), 4).unwrap();
    let cells = l.cells(&(0..64).map(|i| i as f32).collect::<Vec<_>>());
    assert_eq!(cells[59], Some(59.0));
    assert_eq!(cells[60], None);
    assert_eq!(
        l.register_values(&(0..64).map(|i| i as f32).collect::<Vec<_>>()),
        &[60.0, 61.0, 62.0, 63.0]
    );
    // Too small, or more than one partial row.
    assert!(Layout::new(64, Some((7, 8)), 4).is_err());
    assert!(Layout::new(64, Some((10, 8)), 4).is_err());
    assert!(Layout::new(4, None, 4).is_err());
    assert_eq!(maps::parse_grid("16x12"), Ok((16, 12)));
    assert!(maps::parse_grid("16").is_err());
    assert!(maps::parse_grid("0x4").is_err());
}

#[test]
fn lpr_map_is_the_per_patch_norm() {
    // D = 2: channel 0 and channel 1 of every token.
    let c = config(Projector::LinearPatchwise { dim: 2 }, TOKENS);
    let mut reduce = one_hot(0, 1.0);
    reduce.extend(one_hot(1, 1.0));
    let bytes = blob(
        &c,
        &[
            (TensorId::REDUCE_WEIGHT, reduce),
            (TensorId::REDUCE_BIAS, vec![0.0, 0.0]),
        ],
    );
    let aligned = AlignedBuf::from_bytes(&bytes);
    let model = Model::from_bytes(aligned.as_bytes()).unwrap();
    let f: Vec<f32> = (0..TOKENS)
        .flat_map(|p| {
            let mut t = vec![0.0; E];
            t[0] = p as f32 * 0.3;
            t[1] = 4.0 - p as f32 * 0.1;
            t
        })
        .collect();
    let maps = maps::maps_from_features(&model, Features::F32(&f)).unwrap();
    assert_eq!(
        maps.kind,
        MapKind::Magnitude {
            projector: "lpr",
            dim: 2
        }
    );
    assert_eq!(maps.count(), 1);
    for p in 0..TOKENS {
        let (a, b) = (p as f32 * 0.3, 4.0 - p as f32 * 0.1);
        assert!(
            (maps.values[p] - (a * a + b * b).sqrt()).abs() < 1e-5,
            "token {p}"
        );
    }
    // From a bottleneck directly: the same rule.
    let b: Vec<f32> = (0..TOKENS).flat_map(|p| [p as f32, 0.0]).collect();
    let m = maps::maps_from_bottleneck(&model, &b).unwrap();
    assert_eq!(m.values, (0..TOKENS).map(|p| p as f32).collect::<Vec<_>>());
    assert!(maps::maps_from_bottleneck(&model, &b[1..]).is_err());
}

#[test]
fn cap_map_is_the_head_average_of_softmaxes() {
    let c = config(
        Projector::CrossAttention {
            queries: 2,
            heads: 2,
        },
        TOKENS,
    );
    // Query 0: head 0 scores channel 0, head 1 channel 1; query 1: both heads channel 2.
    let scores: Vec<f32> = [
        one_hot(0, 1.0),
        one_hot(1, 1.0),
        one_hot(2, 2.0),
        one_hot(2, 2.0),
    ]
    .concat();
    let bytes = blob(&c, &[(TensorId::SCORE_VECTORS, scores)]);
    let aligned = AlignedBuf::from_bytes(&bytes);
    let model = Model::from_bytes(aligned.as_bytes()).unwrap();
    let mut rng = Rng::new(11);
    let f: Vec<f32> = (0..TOKENS * E).map(|_| 2.0 * rng.uniform()).collect();
    let softmax = |ch: usize, s: f64| -> Vec<f64> {
        let v: Vec<f64> = (0..TOKENS).map(|p| s * f[p * E + ch] as f64).collect();
        let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let z: f64 = v.iter().map(|x| (x - m).exp()).sum();
        v.iter().map(|x| (x - m).exp() / z).collect()
    };
    let (a0, a1, a2) = (softmax(0, 1.0), softmax(1, 1.0), softmax(2, 2.0));
    let maps = maps::maps_from_features(&model, Features::F32(&f)).unwrap();
    assert_eq!(maps.kind, MapKind::CapHeadMean { heads: 2 });
    for p in 0..TOKENS {
        assert!((maps.map(0)[p] as f64 - 0.5 * (a0[p] + a1[p])).abs() < 1e-6);
        assert!((maps.map(1)[p] as f64 - a2[p]).abs() < 1e-6);
    }
    // The f16 form the link carries gives the f16-rounded frame's map.
    let half: Vec<u8> = f
        .iter()
        .flat_map(|x| f16::from_f32(*x).to_le_bytes())
        .collect();
    let rounded: Vec<f32> = f.iter().map(|x| f16::from_f32(*x).to_f32()).collect();
    let from_half = maps::maps_from_features(&model, Features::F16Le(&half)).unwrap();
    let from_rounded = maps::maps_from_features(&model, Features::F32(&rounded)).unwrap();
    for (x, y) in from_half.values.iter().zip(&from_rounded.values) {
        assert!((x - y).abs() < 1e-7);
    }
    // Refusals: a CAP bottleneck has no weights; a short output buffer; a NaN token.
    assert!(maps::maps_from_bottleneck(&model, &vec![0.0; 2 * E]).is_err());
    let mut scratch = vec![0.0; model.requirements().scratch_f32];
    let mut short = vec![0.0; 3];
    assert!(model
        .cap_attention_map(&mut scratch, Features::F32(&f), &mut short)
        .is_err());
    let mut bad = f.clone();
    bad[5 * E + 1] = f32::NAN;
    let mut out = vec![0.0; model.cap_map_len()];
    assert_eq!(
        model.cap_attention_map(&mut scratch, Features::F32(&bad), &mut out),
        Err(policy_core::maps::MapError::Step(
            policy_core::StepError::NonFiniteFeature { token: 5 }
        ))
    );
    assert!(model
        .cap_attention_map(&mut scratch, Features::F32(&f[E..]), &mut out)
        .is_err());
}

/// A log as the controller receives it: Hello, two bottleneck frames, a feature frame in
/// chunks, with a corrupted packet and line noise between them.
fn bridge_log(model: &Model<'_>, model_id: ModelId, maps0: &[f32], maps1: &[f32]) -> Vec<u8> {
    let mut host = LinkHost::new();
    let mut log = host.hello(1, model_id).unwrap();
    for (frame, m) in [(10u32, maps0), (11, maps1)] {
        let packet = host.bottleneck(frame, m).unwrap();
        log.extend_from_slice(&packet);
        if frame == 10 {
            // A copy with one byte flipped (bad CRC), and noise: both skipped.
            let mut broken = packet.clone();
            let n = broken.len();
            broken[n / 2] ^= 0x5A;
            if broken[n / 2] == 0 {
                broken[n / 2] = 1;
            }
            log.extend_from_slice(&broken);
            log.extend_from_slice(&[7, 7, 7, 0]);
        }
    }
    let half: Vec<u8> = frame()
        .iter()
        .flat_map(|x| f16::from_f32(*x).to_le_bytes())
        .collect();
    log.extend(
        host.features(12, &half, model.config().embed_dim, 4)
            .unwrap(),
    );
    log
}

#[test]
fn bridge_log_frames_are_drawn_as_sent() {
    let bytes = pap_blob();
    let aligned = AlignedBuf::from_bytes(&bytes);
    let model = Model::from_bytes(aligned.as_bytes()).unwrap();
    // What a host would send: the maps of two frames.
    let f = frame();
    let m0 = maps::maps_from_features(&model, Features::F32(&f))
        .unwrap()
        .values;
    let m1: Vec<f32> = m0.iter().rev().copied().collect();
    let log_path = tmp("bridge.log");
    std::fs::write(
        &log_path,
        bridge_log(&model, ModelId::of_model(&model), &m0, &m1),
    )
    .unwrap();

    let src = sources::from_bridge_log(&log_path, &model).unwrap();
    let names: Vec<&str> = src.frames.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(names, ["frame000010", "frame000011", "frame000012"]);
    assert_eq!(src.frames[0].payload, Payload::Bottleneck(m0.clone()));
    assert_eq!(src.frames[1].payload, Payload::Bottleneck(m1.clone()));
    assert!(matches!(src.frames[2].payload, Payload::F16Le(ref b) if b.len() == TOKENS * E * 2));
    assert!(
        src.notes
            .iter()
            .filter(|n| n.starts_with("skipped"))
            .count()
            >= 1,
        "{:?}",
        src.notes
    );
    // The reassembled feature frame's maps equal policy-core's on the same f16 frame.
    let from_log = src.frames[2].payload.maps(&model).unwrap();
    let half: Vec<u8> = f
        .iter()
        .flat_map(|x| f16::from_f32(*x).to_le_bytes())
        .collect();
    let direct = maps::maps_from_features(&model, Features::F16Le(&half)).unwrap();
    assert_eq!(from_log.values, direct.values);

    let out = tmp("bridge_maps");
    let _ = std::fs::remove_dir_all(&out);
    let draw = || {
        maps_cmd(&tmp("pap_log.blob"))
            .arg("--bridge-log")
            .arg(&log_path)
            .args(["--grid", "4x6", "--registers", "2", "--scale", "1"])
            .arg("-o")
            .arg(&out)
            .output()
            .unwrap()
    };
    let o = draw();
    // The blob file does not exist yet: a clear error.
    assert_eq!(o.status.code(), Some(2));
    std::fs::write(tmp("pap_log.blob"), &bytes).unwrap();
    let o = draw();
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 3 * (2 + 2));
    // No picture: a grey canvas of 16 px per cell.
    let img = image::open(out.join("frame000011_map2.png"))
        .unwrap()
        .to_rgb8();
    assert_eq!(img.dimensions(), (6 * 16, 4 * 16 + LEGEND_HEIGHT));

    // A log recorded with another model is refused.
    std::fs::write(
        &log_path,
        bridge_log(&model, ModelId::of(b"another model"), &m0, &m1),
    )
    .unwrap();
    assert!(matches!(
        sources::from_bridge_log(&log_path, &model),
        Err(MapsError::Input(m)) if m.contains("model checksum")
    ));
}

#[test]
fn extract_then_maps_uses_the_files_grid_registers_and_pictures() {
    // DINOv2 with 4 registers: 4 x 6 patches + 4 registers = 28 tokens of 32.
    let c = config(Projector::LinearPatchwise { dim: 3 }, 28);
    let blob_path = blob_file(&c, "reg.blob");
    let img = tmp("cam.png");
    std::fs::copy(repo("weights/vit/camera_160x120.png"), &img).unwrap();
    let feats = tmp("reg_features.safetensors");
    let o = extract_cmd(
        "dinov2-vits14-reg",
        Some(&repo("weights/vit/dinov2_reg_config.json")),
        &repo("weights/vit/dinov2_reg.safetensors"),
        &img,
        &feats,
    )
    .output()
    .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let out = tmp("reg_maps");
    let _ = std::fs::remove_dir_all(&out);
    // No --grid, no --registers, no picture: all from the file's metadata; the encoder's
    // geometry (no weights) places the grid on the letterboxed picture.
    let o = maps_cmd(&blob_path)
        .arg("--features")
        .arg(&feats)
        .args(["--encoder", "dinov2-vits14-reg", "--config"])
        .arg(repo("weights/vit/dinov2_reg_config.json"))
        .arg("-o")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let caption = std::fs::read_to_string(out.join("0000_cam.txt")).unwrap();
    assert!(
        caption.contains("grid 4x6 patches (24 patch tokens"),
        "{caption}"
    );
    assert!(caption.contains("4 register tokens"), "{caption}");
    assert!(caption.contains("letterboxed"), "{caption}");
    assert!(
        caption.contains("LPR: L2 norm of each patch's 3 projected values"),
        "{caption}"
    );
    // LPR: one map per frame, same size as through the encoder directly.
    let map = image::open(out.join("0000_cam_map1.png"))
        .unwrap()
        .to_rgb8();
    assert_eq!(map.dimensions(), (358, 240 + LEGEND_HEIGHT));
    assert!(!out.join("0000_cam_map2.png").exists());
}
