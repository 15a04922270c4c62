//! `policy-tools extract`: dense ViT features for images or folders of images, and
//! `policy-tools bench-vit`: one ViT forward timed on random weights.

use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use safetensors::tensor::{Dtype as StDtype, TensorView};

use crate::vit::config::VitConfig;
use crate::vit::{Preprocess, VitEncoder, VitError};

#[derive(clap::Args, Debug, Clone)]
pub struct ExtractArgs {
    /// Encoder name (e.g. dinov2-vitb14, dinov2-vitb14-reg, dune-vitb14, vc1-vitb16,
    /// dinov3-vitb16, radio-v2.5-b16).
    #[arg(long)]
    pub encoder: String,
    /// Checkpoint: .safetensors or .pth, in the family's original, timm or transformers layout.
    #[arg(long)]
    pub weights: PathBuf,
    /// JSON `VitConfig` overriding the named preset (other sizes, other interpolation).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Images (PNG/JPEG) or folders of images (searched recursively, sorted by path).
    #[arg(required = true)]
    pub inputs: Vec<PathBuf>,
    /// Output .safetensors.
    #[arg(short = 'o', long = "output")]
    pub output: PathBuf,
    /// Images per forward pass.
    #[arg(long, default_value_t = 8)]
    pub batch_size: usize,
    /// Half precision mode: f16 weights and activations, f16 features.
    #[arg(long)]
    pub half: bool,
}

#[derive(Debug)]
pub enum ExtractError {
    Vit(VitError),
    NoImages(Vec<PathBuf>),
    Write {
        path: PathBuf,
        message: String,
    },
    /// Features were written for the readable images; these could not be decoded.
    UnreadableImages {
        written: usize,
        output: PathBuf,
        failures: Vec<(PathBuf, String)>,
    },
}

impl fmt::Display for ExtractError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ExtractError::Vit(e) => write!(f, "{e}"),
            ExtractError::NoImages(p) => write!(f, "no PNG/JPEG images found in {p:?}"),
            ExtractError::Write { path, message } => {
                write!(f, "writing {}: {message}", path.display())
            }
            ExtractError::UnreadableImages {
                written,
                output,
                failures,
            } => {
                writeln!(
                    f,
                    "{} unreadable image(s); features of the other {written} written to {}:",
                    failures.len(),
                    output.display()
                )?;
                for (p, e) in failures {
                    writeln!(f, "  {}: {e}", p.display())?;
                }
                Ok(())
            }
        }
    }
}

impl std::error::Error for ExtractError {}

impl From<VitError> for ExtractError {
    fn from(e: VitError) -> Self {
        ExtractError::Vit(e)
    }
}

fn is_image(p: &Path) -> bool {
    matches!(
        p.extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase())
            .as_deref(),
        Some("png" | "jpg" | "jpeg")
    )
}

/// Files as given (whatever their extension: a bad one is reported as unreadable), folders
/// expanded to the images below them.
pub fn collect_images(inputs: &[PathBuf]) -> Result<Vec<PathBuf>, ExtractError> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) -> Result<(), ExtractError> {
        let rd = std::fs::read_dir(dir).map_err(|e| VitError::Io {
            path: dir.into(),
            message: e.to_string(),
        })?;
        let mut entries: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).collect();
        entries.sort();
        for p in entries {
            if p.is_dir() {
                walk(&p, out)?;
            } else if is_image(&p) {
                out.push(p);
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    for p in inputs {
        if p.is_dir() {
            walk(p, &mut out)?;
        } else {
            out.push(p.clone());
        }
    }
    if out.is_empty() {
        return Err(ExtractError::NoImages(inputs.to_vec()));
    }
    Ok(out)
}

pub fn load_config(encoder: &str, config: Option<&Path>) -> Result<VitConfig, VitError> {
    match config {
        Some(path) => {
            let text = std::fs::read_to_string(path).map_err(|e| VitError::Io {
                path: path.into(),
                message: e.to_string(),
            })?;
            let cfg: VitConfig = serde_json::from_str(&text)
                .map_err(|e| VitError::Config(format!("{}: {e}", path.display())))?;
            cfg.validate()?;
            Ok(cfg)
        }
        None => VitConfig::preset(encoder),
    }
}

fn decode(path: &Path, pre: &Preprocess) -> Result<Vec<f32>, String> {
    let img = image::ImageReader::open(path)
        .map_err(|e| e.to_string())?
        .with_guessed_format()
        .map_err(|e| e.to_string())?
        .decode()
        .map_err(|e| e.to_string())?
        .to_rgb8();
    let (w, h) = img.dimensions();
    pre.apply(img.as_raw(), h as usize, w as usize)
        .map_err(|e| e.to_string())
}

fn to_bytes(t: &Tensor, half: bool) -> Result<Vec<u8>, VitError> {
    let flat = t.flatten_all()?;
    Ok(if half {
        flat.to_dtype(DType::F16)?
            .to_vec1::<half::f16>()?
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect()
    } else {
        flat.to_dtype(DType::F32)?
            .to_vec1::<f32>()?
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect()
    })
}

pub fn run(args: &ExtractArgs) -> Result<(), ExtractError> {
    let cfg = load_config(&args.encoder, args.config.as_deref())?;
    let files = collect_images(&args.inputs)?;
    let dtype = if args.half { DType::F16 } else { DType::F32 };
    let encoder = VitEncoder::load(cfg, &args.weights, dtype)?;
    let cfg = encoder.config().clone();
    let pre = Preprocess {
        size: cfg.input_size,
        mean: cfg.mean,
        std: cfg.std,
    };
    let [h, w] = cfg.input_size;

    let bar = indicatif::ProgressBar::new(files.len() as u64);
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{bar:40} {pos}/{len} images {elapsed_precise} eta {eta}",
    ) {
        bar.set_style(style);
    }
    let mut failures: Vec<(PathBuf, String)> = Vec::new();
    let mut done: Vec<String> = Vec::new();
    let (mut feats, mut summary) = (Vec::<u8>::new(), Vec::<u8>::new());
    let mut token_shape = None;
    for chunk in files.chunks(args.batch_size.max(1)) {
        let mut batch = Vec::new();
        let mut names = Vec::new();
        for path in chunk {
            match decode(path, &pre) {
                Ok(px) => {
                    batch.extend(px);
                    names.push(path.display().to_string());
                }
                Err(e) => failures.push((path.clone(), e)),
            }
        }
        if !names.is_empty() {
            let x = Tensor::from_vec(batch, (names.len(), 3, h, w), &Device::Cpu)
                .map_err(VitError::from)?;
            let out = encoder.forward(&x)?;
            token_shape = Some((
                out.features.dim(1).map_err(VitError::from)?,
                out.summary.dim(1).map_err(VitError::from)?,
                out.grid,
            ));
            feats.extend(to_bytes(&out.features, args.half)?);
            summary.extend(to_bytes(&out.summary, args.half)?);
            done.extend(names);
        }
        bar.inc(chunk.len() as u64);
    }
    bar.finish_and_clear();

    if let Some((tokens, n_summary, grid)) = token_shape {
        let n = done.len();
        let e = cfg.embed_dim;
        let st = if args.half {
            StDtype::F16
        } else {
            StDtype::F32
        };
        let werr = |m: String| ExtractError::Write {
            path: args.output.clone(),
            message: m,
        };
        let views = vec![
            (
                "features".to_string(),
                TensorView::new(st, vec![n, tokens, e], &feats).map_err(|e| werr(e.to_string()))?,
            ),
            (
                "summary".to_string(),
                TensorView::new(st, vec![n, n_summary, e], &summary)
                    .map_err(|e| werr(e.to_string()))?,
            ),
        ];
        let mut meta = HashMap::new();
        meta.insert("encoder".into(), args.encoder.clone());
        meta.insert("family".into(), cfg.family.name().into());
        meta.insert("grid".into(), format!("{}x{}", grid.0, grid.1));
        meta.insert("num_patches".into(), (grid.0 * grid.1).to_string());
        meta.insert("num_registers".into(), cfg.num_registers.to_string());
        meta.insert(
            "token_order".into(),
            "features: patches row-major, then registers; summary: CLS/summary tokens".into(),
        );
        meta.insert(
            "images".into(),
            serde_json::to_string(&done).unwrap_or_default(),
        );
        let failed: Vec<String> = failures
            .iter()
            .map(|(p, _)| p.display().to_string())
            .collect();
        meta.insert(
            "failed".into(),
            serde_json::to_string(&failed).unwrap_or_default(),
        );
        safetensors::tensor::serialize_to_file(views, Some(meta), &args.output)
            .map_err(|e| werr(e.to_string()))?;
    }
    if !failures.is_empty() {
        return Err(ExtractError::UnreadableImages {
            written: done.len(),
            output: args.output.clone(),
            failures,
        });
    }
    Ok(())
}

#[derive(clap::Args, Debug, Clone)]
pub struct BenchVitArgs {
    /// Preset whose architecture is timed (weights are random).
    #[arg(long, default_value = "dinov2-vitb14")]
    pub encoder: String,
    #[arg(long, default_value_t = 224)]
    pub size: usize,
    #[arg(long, default_value_t = 5)]
    pub iters: usize,
    #[arg(long, default_value_t = 1)]
    pub warmup: usize,
    #[arg(long)]
    pub half: bool,
    /// Also time the MLP's `(T, E) x (E, 4E)` matmul alone, with the weight stored (E, 4E)
    /// row-major and as the transposed view of a PyTorch `(4E, E)` weight.
    #[arg(long)]
    pub matmul: bool,
}

fn time_ms(iters: usize, mut f: impl FnMut() -> Result<(), VitError>) -> Result<f64, VitError> {
    f()?;
    let mut times = Vec::new();
    for _ in 0..iters.max(1) {
        let t0 = Instant::now();
        f()?;
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(|a, b| a.total_cmp(b));
    Ok(times[times.len() / 2])
}

/// Random weights in the facebookresearch layout of `cfg`.
pub fn random_checkpoint(cfg: &VitConfig) -> Result<crate::vit::checkpoint::TensorMap, VitError> {
    let dev = Device::Cpu;
    let e = cfg.embed_dim;
    let p = cfg.patch_size;
    let mut m = crate::vit::checkpoint::TensorMap::new();
    let mut put = |name: String, dims: &[usize], std: f64| -> Result<(), VitError> {
        m.insert(name, Tensor::randn(0f32, std as f32, dims, &dev)?);
        Ok(())
    };
    put("patch_embed.proj.weight".into(), &[e, 3, p, p], 0.02)?;
    put("patch_embed.proj.bias".into(), &[e], 0.02)?;
    put("cls_token".into(), &[1, 1, e], 0.02)?;
    if cfg.num_registers > 0 {
        put("register_tokens".into(), &[1, cfg.num_registers, e], 0.02)?;
    }
    put("pos_embed".into(), &[1, 1 + 37 * 37, e], 0.02)?;
    for i in 0..cfg.depth {
        let b = format!("blocks.{i}.");
        for (n, d) in [("norm1", e), ("norm2", e)] {
            put(format!("{b}{n}.weight"), &[d], 0.1)?;
            put(format!("{b}{n}.bias"), &[d], 0.1)?;
        }
        put(format!("{b}attn.qkv.weight"), &[3 * e, e], 0.02)?;
        put(format!("{b}attn.qkv.bias"), &[3 * e], 0.02)?;
        put(format!("{b}attn.proj.weight"), &[e, e], 0.02)?;
        put(format!("{b}attn.proj.bias"), &[e], 0.02)?;
        put(format!("{b}mlp.fc1.weight"), &[4 * e, e], 0.02)?;
        put(format!("{b}mlp.fc1.bias"), &[4 * e], 0.02)?;
        put(format!("{b}mlp.fc2.weight"), &[e, 4 * e], 0.02)?;
        put(format!("{b}mlp.fc2.bias"), &[e], 0.02)?;
        put(format!("{b}ls1.gamma"), &[e], 0.1)?;
        put(format!("{b}ls2.gamma"), &[e], 0.1)?;
    }
    put("norm.weight".into(), &[e], 0.1)?;
    put("norm.bias".into(), &[e], 0.1)?;
    Ok(m)
}

/// Prints one line, `candle_ms_per_forward <median>`, that `vit_ref/bench_vit.py` reads.
pub fn run_bench(args: &BenchVitArgs) -> Result<(), VitError> {
    let mut cfg = VitConfig::preset(&args.encoder)?;
    if args.matmul {
        let t = (args.size / cfg.patch_size).pow(2) + 1 + cfg.num_registers;
        let e = cfg.embed_dim;
        let x = Tensor::randn(0f32, 1f32, (t, e), &Device::Cpu)?;
        let w = Tensor::randn(0f32, 1f32, (4 * e, e), &Device::Cpu)?;
        let w_t = w.t()?;
        let w_c = w_t.contiguous()?;
        let flops = 2.0 * (t * e * 4 * e) as f64;
        for (name, rhs) in [("transposed view", &w_t), ("row-major", &w_c)] {
            let ms = time_ms(args.iters * 4, || {
                x.matmul(rhs).map(|_| ()).map_err(VitError::from)
            })?;
            println!(
                "matmul {t}x{e}x{} rhs {name}: {ms:.2} ms, {:.1} GFLOPS",
                4 * e,
                flops / ms / 1e6
            );
        }
        let hd = cfg.head_dim();
        let q = Tensor::randn(0f32, 1f32, (1, cfg.num_heads, t, hd), &Device::Cpu)?;
        let k = Tensor::randn(0f32, 1f32, (1, cfg.num_heads, t, hd), &Device::Cpu)?;
        let ms = time_ms(args.iters * 4, || {
            let s = q.matmul(&k.t()?)?;
            let p = crate::vit::ops::scaled_softmax(s, 0.125)?;
            p.matmul(&q).map(|_| ()).map_err(VitError::from)
        })?;
        let kt = k.t()?;
        let qk = time_ms(args.iters * 4, || {
            q.matmul(&kt).map(|_| ()).map_err(VitError::from)
        })?;
        let s = q.matmul(&kt)?;
        let sm = time_ms(args.iters * 4, || {
            crate::vit::ops::scaled_softmax(s.clone(), 0.125).map(|_| ())
        })?;
        let pv = time_ms(args.iters * 4, || {
            s.matmul(&q).map(|_| ()).map_err(VitError::from)
        })?;
        println!("attention parts: q k^T {qk:.2} ms, softmax {sm:.2} ms, p v {pv:.2} ms");
        let flops = 4.0 * (cfg.num_heads * t * t * hd) as f64;
        println!(
            "attention core {}x{t}x{hd}: {ms:.2} ms, {:.1} GFLOPS",
            cfg.num_heads,
            flops / ms / 1e6
        );
    }
    if cfg.family != crate::vit::Family::Dinov2 {
        return Err(VitError::Config(
            "bench-vit times the DINOv2 architecture (dinov2-vit*14*)".into(),
        ));
    }
    cfg.input_size = [args.size, args.size];
    let params = crate::vit::names::map_checkpoint(random_checkpoint(&cfg)?, &cfg)?;
    let dtype = if args.half { DType::F16 } else { DType::F32 };
    let enc = VitEncoder::from_params(cfg, params, dtype)?;
    let x = Tensor::randn(0f32, 1f32, (1, 3, args.size, args.size), &Device::Cpu)?;
    for _ in 0..args.warmup {
        enc.forward(&x)?;
    }
    let mut times = Vec::new();
    let cpu0 = process_cpu_seconds();
    for _ in 0..args.iters.max(1) {
        let t0 = Instant::now();
        let out = enc.forward(&x)?;
        out.features
            .flatten_all()?
            .sum_all()?
            .to_scalar::<f32>()
            .ok();
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let cpu = cpu0
        .zip(process_cpu_seconds())
        .map(|(a, b)| (b - a) * 1e3 / times.len() as f64);
    times.sort_by(|a, b| a.total_cmp(b));
    println!("candle_ms_per_forward {:.2}", times[times.len() / 2]);
    if let Some(cpu) = cpu {
        println!("candle_cpu_ms_per_forward {cpu:.2}");
    }
    println!("candle_ms_all {times:?}");
    Ok(())
}

/// User + system CPU time of this process (Linux `/proc/self/stat`, clock ticks of 1/100 s):
/// on a shared machine, CPU time is the fairer measure, since waiting for a core is not work.
fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}
