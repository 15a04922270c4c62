//! Where a frame's tokens come from: images through a candle ViT encoder, a features file
//! (`policy-tools extract` output, or a trace's `features`), or a recorded bridge log (the raw
//! byte stream the controller received, replayed through firmware-bridge's own receiver and
//! chunk reassembly).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use firmware_bridge::host::{BridgeLog, LoggedFrame};
use firmware_bridge::link::LinkError;
use image::RgbImage;
use safetensors::{Dtype as StDtype, SafeTensors};

use crate::render::Rect;
use crate::{MapsError, Picture};
use vit::{Preprocess, VitConfig, VitEncoder};

/// A frame's tokens in the form they arrived.
#[derive(Clone, Debug, PartialEq)]
pub enum Payload {
    /// P x E f32 features.
    F32(Vec<f32>),
    /// P x E little-endian f16 features, as the link carries them.
    F16Le(Vec<u8>),
    /// A bottleneck computed on the host and sent to the controller.
    Bottleneck(Vec<f32>),
}

impl Payload {
    /// The frame's maps, computed by policy-core.
    pub fn maps(&self, model: &policy_core::Model<'_>) -> Result<super::TokenMaps, MapsError> {
        use policy_core::Features;
        match self {
            Payload::F32(v) => super::maps_from_features(model, Features::F32(v)),
            Payload::F16Le(b) => super::maps_from_features(model, Features::F16Le(b)),
            Payload::Bottleneck(b) => super::maps_from_bottleneck(model, b),
        }
    }
}

/// One frame to draw maps for: its name, its tokens, and its picture when known.
pub struct InputFrame {
    pub name: String,
    pub payload: Payload,
    /// Set when the source knows the picture (images through the encoder).
    pub picture: Option<Picture>,
}

/// The frames read from one source, and what the source says about the token layout.
pub struct InputFrames {
    pub frames: Vec<InputFrame>,
    pub grid: Option<(usize, usize)>,
    pub registers: Option<usize>,
    /// Pictures named by the source (a features file's `images` metadata).
    pub image_paths: Vec<PathBuf>,
    /// Lines for the user (what was skipped in a log, and why).
    pub notes: Vec<String>,
}

pub fn read_image(path: &Path) -> Result<RgbImage, MapsError> {
    let err = |e: String| MapsError::Image {
        path: path.into(),
        message: e,
    };
    Ok(image::ImageReader::open(path)
        .map_err(|e| err(e.to_string()))?
        .with_guessed_format()
        .map_err(|e| err(e.to_string()))?
        .decode()
        .map_err(|e| err(e.to_string()))?
        .to_rgb8())
}

/// The image as the encoder sees it: scaled into the encoder input keeping its aspect ratio
/// and centred on black padding (`vit::preprocess`), at the image's own resolution times
/// `scale`. The patch grid covers the input's top-left `rows*patch x cols*patch` pixels.
pub fn encoder_picture(img: &RgbImage, cfg: &VitConfig, scale: u32) -> Picture {
    let pre = Preprocess {
        size: cfg.input_size,
        mean: cfg.mean,
        std: cfg.std,
    };
    let (w, h) = img.dimensions();
    let pl = pre.placement(h as usize, w as usize);
    let [th, tw] = cfg.input_size;
    let sx = w as f32 / pl.width.max(1) as f32 * scale as f32;
    let sy = h as f32 / pl.height.max(1) as f32 * scale as f32;
    let px = |v: usize, s: f32| (v as f32 * s).round() as u32;
    let mut canvas = RgbImage::new(px(tw, sx).max(1), px(th, sy).max(1));
    let scaled = image::imageops::resize(
        img,
        w * scale,
        h * scale,
        image::imageops::FilterType::Triangle,
    );
    image::imageops::replace(
        &mut canvas,
        &scaled,
        px(pl.left, sx) as i64,
        px(pl.top, sy) as i64,
    );
    let (rows, cols) = cfg.grid();
    Picture {
        grid: Rect::from_origin(
            px(cols * cfg.patch_size, sx).min(canvas.width()),
            px(rows * cfg.patch_size, sy).min(canvas.height()),
        ),
        image: canvas,
        note: format!(
            "the image letterboxed as the encoder sees it ({}x{} input, black padding), x{scale}",
            tw, th
        ),
    }
}

/// `image` with the patch grid spread over all of it.
fn whole_grid(image: RgbImage, note: String) -> Picture {
    Picture {
        grid: Rect::from_origin(image.width(), image.height()),
        image,
        note,
    }
}

/// The image itself, scaled by `scale`, with the grid spread over all of it.
pub fn plain_picture(img: &RgbImage, scale: u32, what: &str) -> Picture {
    let (w, h) = img.dimensions();
    let image = image::imageops::resize(
        img,
        w * scale,
        h * scale,
        image::imageops::FilterType::Triangle,
    );
    whole_grid(
        image,
        format!("{what}, x{scale}, the patch grid spread over the whole picture"),
    )
}

/// A grey canvas, 16 pixels per cell times `scale`, when there is no picture.
pub fn blank_picture((rows, cols): (usize, usize), scale: u32) -> Picture {
    let cell = 16 * scale;
    let image = RgbImage::from_pixel(cols as u32 * cell, rows as u32 * cell, image::Rgb([96; 3]));
    whole_grid(image, "no picture (grey canvas)".into())
}

/// Runs each image through the encoder; features are patch tokens row-major, then registers.
pub fn from_images(
    cfg: VitConfig,
    weights: &Path,
    half: bool,
    images: &[PathBuf],
    scale: u32,
) -> Result<InputFrames, MapsError> {
    // Decode everything first: an unreadable image fails before the encoder loads.
    let decoded: Vec<RgbImage> = images
        .iter()
        .map(|p| read_image(p))
        .collect::<Result<_, _>>()?;
    let dtype = if half { DType::F16 } else { DType::F32 };
    let encoder = VitEncoder::load(cfg, weights, dtype)?;
    let cfg = encoder.config().clone();
    let pre = Preprocess {
        size: cfg.input_size,
        mean: cfg.mean,
        std: cfg.std,
    };
    let [h, w] = cfg.input_size;
    let mut frames = Vec::new();
    let mut grid = None;
    for (path, img) in images.iter().zip(&decoded) {
        let (iw, ih) = img.dimensions();
        let px = pre.apply(img.as_raw(), ih as usize, iw as usize)?;
        let x = Tensor::from_vec(px, (1, 3, h, w), &Device::Cpu).map_err(vit::VitError::from)?;
        let out = encoder.forward(&x)?;
        grid = Some(out.grid);
        let features = out
            .features
            .to_dtype(DType::F32)
            .and_then(|t| t.flatten_all())
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(vit::VitError::from)?;
        frames.push(InputFrame {
            name: stem(path),
            payload: Payload::F32(features),
            picture: Some(encoder_picture(img, &cfg, scale)),
        });
    }
    Ok(InputFrames {
        frames,
        grid,
        registers: Some(cfg.num_registers),
        image_paths: images.to_vec(),
        notes: Vec::new(),
    })
}

pub fn stem(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "image".into())
}

/// Frame indices: `3`, `0..4` (end excluded), `2..=5`, comma-separated.
pub fn parse_frames(spec: &str) -> Result<Vec<usize>, String> {
    let mut out = Vec::new();
    for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let num = |s: &str| {
            s.trim()
                .parse::<usize>()
                .map_err(|_| format!("frames `{spec}`: `{s}` is not an index"))
        };
        if let Some((a, b)) = part.split_once("..=") {
            out.extend(num(a)?..=num(b)?);
        } else if let Some((a, b)) = part.split_once("..") {
            out.extend(num(a)?..num(b)?);
        } else {
            out.push(num(part)?);
        }
    }
    if out.is_empty() {
        return Err(format!("frames `{spec}` selects nothing"));
    }
    Ok(out)
}

/// A `features` tensor `(N, P, E)` or `(P, E)`, f16 or f32, from a safetensors file. Grid and
/// registers come from the metadata `policy-tools extract` writes (`grid`, `num_registers`),
/// or a trace's `fixture` record (`registers`).
pub fn from_features_file(
    path: &Path,
    frames: Option<&[usize]>,
    tokens: usize,
    embed_dim: usize,
) -> Result<InputFrames, MapsError> {
    let bytes = std::fs::read(path).map_err(|e| MapsError::Io {
        path: path.into(),
        message: e.to_string(),
    });
    let bytes = bytes.map_err(|e| MapsError::Input(format!("features {e}")))?;
    let bad = |m: String| MapsError::Input(format!("{}: {m}", path.display()));
    let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
    let meta: HashMap<String, String> = meta.metadata().clone().unwrap_or_default();
    let st = SafeTensors::deserialize(&bytes).map_err(|e| bad(e.to_string()))?;
    let t = st
        .tensor("features")
        .map_err(|_| bad("no `features` tensor".into()))?;
    let shape = t.shape().to_vec();
    let (n, p, e) = match shape[..] {
        [n, p, e] => (n, p, e),
        [p, e] => (1, p, e),
        _ => {
            return Err(bad(format!(
                "`features` has shape {shape:?}, expected (N, P, E)"
            )))
        }
    };
    if (p, e) != (tokens, embed_dim) {
        return Err(bad(format!(
            "`features` frames are {p} tokens x {e}; the blob expects {tokens} x {embed_dim}"
        )));
    }
    let size = match t.dtype() {
        StDtype::F16 => 2,
        StDtype::F32 => 4,
        other => return Err(bad(format!("`features` is {other:?}; expected F16 or F32"))),
    };
    let frame_bytes = p * e * size;
    let data = t.data();
    let picks: Vec<usize> = match frames {
        Some(f) => f.to_vec(),
        None => (0..n).collect(),
    };
    let image_names: Vec<String> = meta
        .get("images")
        .and_then(|s| serde_json::from_str(s).ok())
        .unwrap_or_default();
    let mut out = Vec::new();
    for &i in &picks {
        let chunk = data
            .get(i * frame_bytes..(i + 1) * frame_bytes)
            .ok_or_else(|| bad(format!("frame {i} is past the file's {n} frames")))?;
        let payload = if size == 2 {
            Payload::F16Le(chunk.to_vec())
        } else {
            Payload::F32(
                chunk
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect(),
            )
        };
        let name = match image_names.get(i) {
            Some(img) => format!("{i:04}_{}", stem(Path::new(img))),
            None => format!("frame{i:04}"),
        };
        out.push(InputFrame {
            name,
            payload,
            picture: None,
        });
    }
    let fixture: Option<serde_json::Value> = meta
        .get("fixture")
        .and_then(|s| serde_json::from_str(s).ok());
    let registers = meta
        .get("num_registers")
        .and_then(|s| s.parse().ok())
        .or_else(|| {
            fixture
                .as_ref()
                .and_then(|f| f.get("registers")?.as_u64())
                .map(|r| r as usize)
        });
    let grid = meta.get("grid").and_then(|g| super::parse_grid(g).ok());
    let image_paths = picks
        .iter()
        .filter_map(|&i| image_names.get(i).map(PathBuf::from))
        .collect();
    Ok(InputFrames {
        frames: out,
        grid,
        registers,
        image_paths,
        notes: Vec::new(),
    })
}

/// Every frame of a bridge log the controller would have stepped on, read by firmware-bridge's
/// own receiver and chunk reassembly (`firmware_bridge::host::BridgeLog`): bottleneck frames as
/// sent, feature frames whose chunks all arrived in order, exactly once, within one session.
/// What the controller would have refused or dropped is skipped and counted in `notes`. A
/// Hello naming another model (or schema) is an error: its frames were computed for that model.
pub fn from_bridge_log(
    path: &Path,
    model: &policy_core::Model<'_>,
) -> Result<InputFrames, MapsError> {
    let bytes = std::fs::read(path).map_err(|e| MapsError::Io {
        path: path.into(),
        message: e.to_string(),
    });
    let bytes = bytes.map_err(|e| MapsError::Input(format!("bridge log {e}")))?;
    let log = BridgeLog::read(&bytes, model);
    match log.handshake_refusal() {
        Some(LinkError::ModelMismatch { got, expected }) => {
            return Err(MapsError::Input(format!(
                "{}: the log's Hello names model checksum {got:#010x}; this blob's is \
                 {expected:#010x}",
                path.display()
            )))
        }
        Some(e) => return Err(MapsError::Input(format!("{}: {e}", path.display()))),
        None => {}
    }
    let frames: Vec<InputFrame> = log
        .frames
        .into_iter()
        .map(|f| {
            let name = format!("frame{:06}", f.id());
            let payload = match f {
                LoggedFrame::Features { data, .. } => Payload::F16Le(data),
                LoggedFrame::Bottleneck { values, .. } => Payload::Bottleneck(values),
            };
            InputFrame {
                name,
                payload,
                picture: None,
            }
        })
        .collect();
    let c = log.counters;
    let mut notes = vec![format!(
        "bridge log {}: {} packets accepted ({} drawable frames, {} other messages)",
        path.display(),
        c.packets_ok,
        frames.len(),
        log.other_messages
    )];
    let mut dropped = BTreeMap::<String, usize>::new();
    for d in &log.dropped {
        let why = match d.refusal {
            Some(e) => format!("{}: {e}", d.reason),
            None => d.reason.to_string(),
        };
        *dropped.entry(why).or_default() += 1;
    }
    for (n, what) in [
        (c.framing_errors, "COBS framing errors".to_string()),
        (c.crc_errors, "packets with a bad CRC".to_string()),
        (
            c.malformed,
            "packets with an unparseable message".to_string(),
        ),
        (
            c.refused_before_hello,
            "packets before a Hello for this model".to_string(),
        ),
        (
            c.stale_or_duplicate,
            "duplicate or reordered packets".to_string(),
        ),
    ] {
        if n > 0 {
            notes.push(format!("skipped {n} {what}"));
        }
    }
    for (why, n) in dropped {
        notes.push(format!(
            "skipped {n} frames the controller would drop ({why})"
        ));
    }
    if frames.is_empty() {
        return Err(MapsError::Input(format!(
            "{}: no bottleneck frame and no complete feature frame for this blob ({})",
            path.display(),
            notes.join("; ")
        )));
    }
    Ok(InputFrames {
        frames,
        grid: None,
        registers: None,
        image_paths: Vec::new(),
        notes,
    })
}
