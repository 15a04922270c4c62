//! Dense ViT features of image files: finding the images, decoding them through the encoder's
//! preprocessing, and the `.safetensors` features file that `policy-tools extract` writes
//! (`features` `(N, P + R, E)`, `summary` `(N, C, E)`, and metadata naming the images).

use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use safetensors::tensor::{Dtype as StDtype, TensorView};

use crate::config::VitConfig;
use crate::presets::{load, preset, preset_names};
use crate::weights_file::TensorMap;
use crate::{DenseTokens, Family, Preprocess, VitEncoder, VitError};

#[derive(Debug)]
pub enum ExtractError {
    Vit(VitError),
    NoImages(Vec<PathBuf>),
    Write {
        path: PathBuf,
        message: String,
    },
    /// No image could be decoded: nothing was written.
    NoneReadable {
        output: PathBuf,
        failures: Vec<(PathBuf, String)>,
    },
    /// The checkpoint is of another size or family than the encoder named: `summary` says
    /// what it looks like, `detail` is the loader's error.
    WrongCheckpoint {
        summary: String,
        detail: Box<VitError>,
    },
    /// Features were written for the readable images; these could not be decoded.
    UnreadableImages {
        written: usize,
        output: PathBuf,
        failures: Vec<(PathBuf, String)>,
    },
}

/// One line per image that could not be read, with why.
fn list_failures(f: &mut fmt::Formatter<'_>, failures: &[(PathBuf, String)]) -> fmt::Result {
    for (p, e) in failures {
        writeln!(f, "  {}: {e}", p.display())?;
    }
    Ok(())
}

impl fmt::Display for ExtractError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ExtractError::Vit(e) => write!(f, "{e}"),
            ExtractError::NoImages(p) => write!(f, "no PNG/JPEG images found in {p:?}"),
            ExtractError::Write { path, message } => {
                write!(f, "writing {}: {message}", path.display())
            }
            ExtractError::NoneReadable { output, failures } => {
                writeln!(
                    f,
                    "none of the {} image(s) could be read; nothing was written to {}:",
                    failures.len(),
                    output.display()
                )?;
                list_failures(f, failures)
            }
            ExtractError::WrongCheckpoint { summary, detail } => {
                write!(f, "{summary}\n  details: {}", Abridged(detail))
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
                list_failures(f, failures)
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

/// A loader error with its key lists cut to the first few.
struct Abridged<'a>(&'a VitError);

impl fmt::Display for Abridged<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let (what, layout, keys) = match self.0 {
            VitError::MissingKeys { layout, keys } => ("missing", layout, keys),
            VitError::UnknownKeys { layout, keys } => ("unknown", layout, keys),
            other => return write!(f, "{other}"),
        };
        const SHOWN: usize = 6;
        write!(
            f,
            "{layout} checkpoint: {} {what} key(s): {}",
            keys.len(),
            keys.iter()
                .take(SHOWN)
                .cloned()
                .collect::<Vec<_>>()
                .join(", ")
        )?;
        if keys.len() > SHOWN {
            write!(f, ", ... ({} more)", keys.len() - SHOWN)?;
        }
        Ok(())
    }
}

/// The encoder's config: the preset `encoder`, or the JSON `VitConfig` in `config`. The name
/// must be a preset, or, with `config`, start with the config's family (`dinov2-tiny`).
pub fn encoder_config(encoder: &str, config: Option<&Path>) -> Result<VitConfig, VitError> {
    let Some(path) = config else {
        return preset(encoder);
    };
    let bytes = std::fs::read(path).map_err(|e| {
        let reason = match e.kind() {
            std::io::ErrorKind::IsADirectory => "is a directory, expected a JSON file".into(),
            std::io::ErrorKind::NotFound => "no such file".into(),
            _ => e.to_string(),
        };
        VitError::Config(format!("{}: {reason}", path.display()))
    })?;
    if std::str::from_utf8(&bytes).is_err() {
        return Err(VitError::Config(format!(
            "{}: not UTF-8 text: a JSON VitConfig was expected",
            path.display()
        )));
    }
    let cfg = load(encoder, Some(path))?;
    let family = cfg.family.name();
    let preset = preset_names().contains(&encoder);
    if !preset && !encoder.starts_with(&format!("{family}-")) {
        return Err(VitError::Config(format!(
            "unknown encoder `{encoder}`: name a preset ({}) or, with --config, a name that \
             starts with its family (`{family}-...`)",
            preset_names().join(", ")
        )));
    }
    Ok(cfg)
}

/// What a checkpoint's tensors say about the model they belong to.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckpointShape {
    pub depth: usize,
    pub embed_dim: Option<usize>,
    pub registers: usize,
    /// Only when the key names leave no doubt.
    pub family: Option<Family>,
}

impl CheckpointShape {
    pub fn of(map: &TensorMap) -> Self {
        let dims = |suffix: &str| {
            map.iter()
                .find(|(k, _)| k.ends_with(suffix))
                .map(|(_, t)| t.dims().to_vec())
        };
        let mut blocks = std::collections::BTreeSet::new();
        for key in map.keys() {
            let parts: Vec<&str> = key.split('.').collect();
            for w in parts.windows(2) {
                if matches!(w[0], "blocks" | "layer" | "layers") {
                    if let Ok(i) = w[1].parse::<usize>() {
                        blocks.insert(i);
                    }
                }
            }
        }
        let embed_dim = dims("cls_token")
            .and_then(|d| d.last().copied())
            .or_else(|| dims("norm.weight").and_then(|d| d.first().copied()));
        let registers = dims("register_tokens")
            .or_else(|| dims("storage_tokens"))
            .and_then(|d| d.get(1).copied())
            .unwrap_or(0);
        let any = |needle: &str| map.keys().any(|k| k.contains(needle));
        let family = if any("radio_model") || any("input_conditioner") {
            Some(Family::Radio)
        } else if any("rope") || any("storage_tokens") || any("embeddings.patch_embeddings.weight")
        {
            Some(Family::Dinov3)
        } else if any("teacher_norms") {
            Some(Family::Dune)
        } else {
            None
        };
        CheckpointShape {
            depth: blocks.len(),
            embed_dim,
            registers,
            family,
        }
    }

    fn fits(&self, cfg: &VitConfig) -> bool {
        self.depth == cfg.depth
            && self.embed_dim.is_none_or(|e| e == cfg.embed_dim)
            && self.registers == cfg.num_registers
            && self.family.is_none_or(|f| f == cfg.family)
    }

    fn describe(&self) -> String {
        let width = self
            .embed_dim
            .map_or("unknown width".to_string(), |e| format!("width {e}"));
        let family = self.family.map_or(String::new(), |f| {
            format!(", the key names of a {} checkpoint", f.name())
        });
        format!(
            "depth {}, {width}, {} register(s){family}",
            self.depth, self.registers
        )
    }
}

/// Explains a checkpoint the encoder could not load when it looks like another size or family:
/// what it has, what the encoder expects, and the presets that would fit.
pub fn explain_load_error(
    error: VitError,
    weights: &Path,
    encoder: &str,
    cfg: &VitConfig,
) -> ExtractError {
    let keyed = matches!(
        error,
        VitError::MissingKeys { .. } | VitError::UnknownKeys { .. } | VitError::Shape { .. }
    );
    let Some(shape) = keyed
        .then(|| crate::weights_file::load(weights).ok())
        .flatten()
        .map(|map| CheckpointShape::of(&map))
    else {
        return ExtractError::Vit(error);
    };
    if shape.fits(cfg) {
        return ExtractError::Vit(error);
    }
    let fitting: Vec<&str> = preset_names()
        .into_iter()
        .filter(|n| preset(n).is_ok_and(|c| shape.fits(&c)))
        .collect();
    let advice = if fitting.is_empty() {
        "no preset has these sizes: give --config with the checkpoint's (a JSON VitConfig, \
         like weights/vit/*_config.json)"
            .to_string()
    } else {
        format!(
            "give --encoder {} or a --config with the checkpoint's sizes",
            fitting.join(" / ")
        )
    };
    ExtractError::WrongCheckpoint {
        summary: format!(
            "{} looks like a different model than {encoder}: it has {}, {encoder} is {} with \
             depth {}, width {}, {} register(s); {advice}",
            weights.display(),
            shape.describe(),
            cfg.family.name(),
            cfg.depth,
            cfg.embed_dim,
            cfg.num_registers
        ),
        detail: Box::new(error),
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

/// One image file, decoded and preprocessed to the encoder's `(3, H, W)` input.
pub fn decode(path: &Path, pre: &Preprocess) -> Result<Vec<f32>, String> {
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

/// The images of `paths` that decode, as one `(N, 3, H, W)` batch with their names; the
/// others are added to `failures`. `None` when none decodes.
pub fn decode_batch(
    paths: &[PathBuf],
    pre: &Preprocess,
    failures: &mut Vec<(PathBuf, String)>,
) -> Result<Option<(Tensor, Vec<String>)>, VitError> {
    let mut pixels = Vec::new();
    let mut names = Vec::new();
    for path in paths {
        match decode(path, pre) {
            Ok(px) => {
                pixels.extend(px);
                names.push(path.display().to_string());
            }
            Err(e) => failures.push((path.clone(), e)),
        }
    }
    if names.is_empty() {
        return Ok(None);
    }
    let [h, w] = pre.size;
    let x = Tensor::from_vec(pixels, (names.len(), 3, h, w), &Device::Cpu)?;
    Ok(Some((x, names)))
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

/// The features file being filled, batch by batch: raw little-endian f32 (or f16 with
/// `half`) features and summary tokens, and the names of the images they came from.
pub struct FeatureFile {
    half: bool,
    features: Vec<u8>,
    summary: Vec<u8>,
    /// (tokens, summary tokens, patch grid) of the batches so far.
    shape: Option<(usize, usize, (usize, usize))>,
    images: Vec<String>,
}

impl FeatureFile {
    pub fn new(half: bool) -> Self {
        FeatureFile {
            half,
            features: Vec::new(),
            summary: Vec::new(),
            shape: None,
            images: Vec::new(),
        }
    }

    /// Appends one batch: the encoder's output for the images `names`.
    pub fn push(&mut self, out: &DenseTokens, names: Vec<String>) -> Result<(), VitError> {
        self.shape = Some((out.features.dim(1)?, out.summary.dim(1)?, out.grid));
        self.features.extend(to_bytes(&out.features, self.half)?);
        self.summary.extend(to_bytes(&out.summary, self.half)?);
        self.images.extend(names);
        Ok(())
    }

    /// (tokens, summary tokens, patch grid) of every frame, once a batch was pushed.
    pub fn shape(&self) -> Option<(usize, usize, (usize, usize))> {
        self.shape
    }

    /// The images whose features are held.
    pub fn images(&self) -> &[String] {
        &self.images
    }

    /// Writes the file, with `encoder` and `cfg` described in its metadata and the images in
    /// `failed` listed as left out. Writes nothing when no batch was pushed.
    pub fn write(
        &self,
        path: &Path,
        encoder: &str,
        cfg: &VitConfig,
        failed: &[PathBuf],
    ) -> Result<(), ExtractError> {
        let Some((tokens, n_summary, grid)) = self.shape else {
            return Ok(());
        };
        let n = self.images.len();
        let e = cfg.embed_dim;
        let st = if self.half {
            StDtype::F16
        } else {
            StDtype::F32
        };
        let werr = |m: String| ExtractError::Write {
            path: path.to_path_buf(),
            message: m,
        };
        let views = vec![
            (
                "features".to_string(),
                TensorView::new(st, vec![n, tokens, e], &self.features)
                    .map_err(|e| werr(e.to_string()))?,
            ),
            (
                "summary".to_string(),
                TensorView::new(st, vec![n, n_summary, e], &self.summary)
                    .map_err(|e| werr(e.to_string()))?,
            ),
        ];
        let mut meta = HashMap::new();
        meta.insert("encoder".into(), encoder.to_string());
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
            serde_json::to_string(&self.images).unwrap_or_default(),
        );
        let failed: Vec<String> = failed.iter().map(|p| p.display().to_string()).collect();
        meta.insert(
            "failed".into(),
            serde_json::to_string(&failed).unwrap_or_default(),
        );
        // Written as any file the user asks for: atomically, with the user's umask.
        let bytes =
            safetensors::tensor::serialize(views, Some(meta)).map_err(|e| werr(e.to_string()))?;
        host_files::write_atomic(path, &bytes).map_err(|e| match e {
            host_files::FileError::Output { source, .. } => werr(source.to_string()),
            other => werr(other.to_string()),
        })
    }
}

/// What `policy-tools extract` is asked for.
#[derive(Clone, Debug)]
pub struct ExtractRequest {
    /// A preset name, or with `config` a name that starts with the config's family.
    pub encoder: String,
    pub weights: PathBuf,
    /// A JSON `VitConfig` overriding the preset.
    pub config: Option<PathBuf>,
    /// Images, or folders searched recursively.
    pub inputs: Vec<PathBuf>,
    pub output: PathBuf,
    /// Images per forward pass.
    pub batch_size: usize,
    /// f16 weights, activations and features.
    pub half: bool,
}

/// What an extraction wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct Extracted {
    pub frames: usize,
    /// Tokens per frame (patches, then registers).
    pub tokens: usize,
    pub summary_tokens: usize,
    /// Rows x columns of patches.
    pub grid: (usize, usize),
    pub registers: usize,
    pub embed_dim: usize,
}

/// How far an extraction is, for whoever shows it.
pub enum Progress<'a> {
    /// The encoder is loaded (its layout and position rule are known), `images` to go.
    Loaded {
        encoder: &'a VitEncoder,
        images: usize,
    },
    /// `n` more images were encoded or failed.
    Images(usize),
    /// The file is written (an error for unreadable images may follow).
    Written(&'a Extracted),
}

/// Writes the features of every readable image of `req`; the unreadable ones make it an
/// error ([`ExtractError::UnreadableImages`]) after the file is written.
pub fn extract(
    req: &ExtractRequest,
    mut progress: impl FnMut(Progress<'_>),
) -> Result<Extracted, ExtractError> {
    let cfg: VitConfig = encoder_config(&req.encoder, req.config.as_deref())?;
    let files = collect_images(&req.inputs)?;
    if req.weights.is_dir() {
        return Err(ExtractError::Vit(VitError::Checkpoint {
            path: req.weights.clone(),
            message: "is a directory, expected a checkpoint file".into(),
        }));
    }
    let dtype = if req.half { DType::F16 } else { DType::F32 };
    let encoder = VitEncoder::load(cfg.clone(), &req.weights, dtype)
        .map_err(|e| explain_load_error(e, &req.weights, &req.encoder, &cfg))?;
    progress(Progress::Loaded {
        encoder: &encoder,
        images: files.len(),
    });
    // The encoder's config: RADIO's mean and std come from its checkpoint.
    let cfg = encoder.config().clone();
    let pre = Preprocess {
        size: cfg.input_size,
        mean: cfg.mean,
        std: cfg.std,
    };
    let mut failures: Vec<(PathBuf, String)> = Vec::new();
    let mut file = FeatureFile::new(req.half);
    for chunk in files.chunks(req.batch_size.max(1)) {
        if let Some((x, names)) = decode_batch(chunk, &pre, &mut failures)? {
            file.push(&encoder.forward(&x)?, names)?;
        }
        progress(Progress::Images(chunk.len()));
    }
    let Some((tokens, summary_tokens, grid)) = file.shape() else {
        return Err(ExtractError::NoneReadable {
            output: req.output.clone(),
            failures,
        });
    };
    let failed: Vec<PathBuf> = failures.iter().map(|(p, _)| p.clone()).collect();
    file.write(&req.output, &req.encoder, &cfg, &failed)?;
    let written = Extracted {
        frames: file.images().len(),
        tokens,
        summary_tokens,
        grid,
        registers: cfg.num_registers,
        embed_dim: cfg.embed_dim,
    };
    progress(Progress::Written(&written));
    if !failures.is_empty() {
        return Err(ExtractError::UnreadableImages {
            written: written.frames,
            output: req.output.clone(),
            failures,
        });
    }
    Ok(written)
}
