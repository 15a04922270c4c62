//! One run of `policy-tools maps`: the projector's maps of images (through a ViT encoder), of
//! a features file, or of a recorded bridge log, drawn over the pictures.
//!
//! A run: check the options, read the blob, open the source of frames, place the patch grid,
//! choose the pictures to draw on, then draw and write every frame's maps.

use std::collections::HashSet;
use std::path::PathBuf;

use blob_files::read_blob;
use policy_core::Model;
use vit::extract::encoder_config;
use vit::VitConfig;

use crate::render::Upsample;
use crate::sources::{self, InputFrames};
use crate::{DrawOptions, Layout, MapKind, MapsError, Picture};

#[derive(Debug, Clone)]
pub struct MapsRequest {
    /// The firmware blob (PAP, LPR, PCA or CAP; SAP has no per-patch map).
    pub blob: PathBuf,
    /// Encoder to run on the images (as `extract`). With --features, only its input geometry is
    /// used, to place the grid on the letterboxed picture.
    pub encoder: Option<String>,
    /// Encoder checkpoint.
    pub weights: Option<PathBuf>,
    /// JSON `VitConfig` overriding the named preset.
    pub config: Option<PathBuf>,
    /// Half precision encoder.
    pub half: bool,
    /// Features already extracted: a .safetensors with `features` (N, P, E), f16 or f32.
    pub features: Option<PathBuf>,
    /// A recorded bridge log (raw COBS-framed downlink bytes): its bottleneck frames, and its
    /// feature frames reassembled.
    pub bridge_log: Option<PathBuf>,
    /// Frames of --features to draw: `3`, `0..4`, `2..=5`, comma-separated (default all).
    pub frames: Option<String>,
    /// Patch grid, rows x columns (`16x16`). Default: the encoder's or the features file's, or
    /// the square root of the patch count.
    pub grid: Option<(usize, usize)>,
    /// Register tokens after the patches. Default: the encoder's or the file's, else 0.
    pub registers: Option<usize>,
    /// Images: encoded with --encoder; with --features or --bridge-log, the pictures to draw on
    /// (one for every frame, or one per frame).
    pub images: Vec<PathBuf>,
    /// Output folder (created).
    pub output: PathBuf,
    /// Pictures are drawn at this multiple of the image size.
    pub scale: u32,
    /// Opacity of the colour over the picture, 0..1.
    pub alpha: f32,
    /// Bilinear between cell centres instead of one colour per patch.
    pub smooth: bool,
    /// One colour scale for all maps of a frame (default: one per map).
    pub shared_scale: bool,
}

/// What a run wrote.
#[derive(Debug)]
pub struct MapsReport {
    pub frames: usize,
    pub maps_per_frame: usize,
    pub kind: MapKind,
    pub files: Vec<PathBuf>,
    pub notes: Vec<String>,
}

fn usage(m: &str) -> MapsError {
    MapsError::Usage(m.into())
}

/// Unique file stems: a repeated name gets `_2`, `_3`, ...
fn unique(name: &str, seen: &mut HashSet<String>) -> String {
    let mut candidate = name.to_string();
    let mut i = 2;
    while !seen.insert(candidate.clone()) {
        candidate = format!("{name}_{i}");
        i += 1;
    }
    candidate
}

fn check_drawing_options(args: &MapsRequest) -> Result<(), MapsError> {
    if !(args.alpha >= 0.0 && args.alpha <= 1.0) {
        return Err(usage("--alpha must be within 0..1"));
    }
    if args.scale == 0 || args.scale > 16 {
        return Err(usage("--scale must be within 1..16"));
    }
    Ok(())
}

/// The frames to draw, and the geometry of an encoder named alongside --features (without its
/// weights), which places the grid on the letterboxed picture.
fn open_source(
    args: &MapsRequest,
    model: &Model<'_>,
) -> Result<(InputFrames, Option<VitConfig>), MapsError> {
    let c = model.config();
    let frames = args
        .frames
        .as_deref()
        .map(sources::parse_frames)
        .transpose()
        .map_err(MapsError::Usage)?;
    if let Some(path) = &args.features {
        let encoder_cfg = args
            .encoder
            .as_deref()
            .map(|name| encoder_config(name, args.config.as_deref()))
            .transpose()?;
        let source = sources::from_features_file(path, frames.as_deref(), c.tokens, c.embed_dim)?;
        return Ok((source, encoder_cfg));
    }
    if let Some(path) = &args.bridge_log {
        if frames.is_some() {
            return Err(usage("--frames applies to --features"));
        }
        return Ok((sources::from_bridge_log(path, model)?, None));
    }
    let (Some(name), Some(weights)) = (&args.encoder, &args.weights) else {
        return Err(usage(
            "give --encoder and --weights with images, or --features, or --bridge-log",
        ));
    };
    if args.images.is_empty() {
        return Err(usage("no images to encode"));
    }
    if frames.is_some() {
        return Err(usage("--frames applies to --features"));
    }
    let cfg = encoder_config(name, args.config.as_deref())?;
    let (rows, cols) = cfg.grid();
    let tokens = rows * cols + cfg.num_registers;
    if (tokens, cfg.embed_dim) != (c.tokens, c.embed_dim) {
        return Err(MapsError::Input(format!(
            "encoder {name} emits {tokens} tokens ({rows}x{cols} patches + {} registers) of \
             {}, the blob expects {} tokens of {}",
            cfg.num_registers, cfg.embed_dim, c.tokens, c.embed_dim
        )));
    }
    let source = sources::from_images(cfg, weights, args.half, &args.images, args.scale)?;
    Ok((source, None))
}

/// Pictures for the frames that come without one: the images given, else the ones a features
/// file names (when they can still be read), else none (a grey canvas).
fn background_paths(args: &MapsRequest, source: &InputFrames) -> Result<Vec<PathBuf>, MapsError> {
    if source.frames.iter().all(|f| f.picture.is_some()) {
        return Ok(Vec::new());
    }
    if !args.images.is_empty() {
        if args.images.len() != 1 && args.images.len() != source.frames.len() {
            return Err(MapsError::Input(format!(
                "{} images for {} frames: give one picture for all, or one per frame",
                args.images.len(),
                source.frames.len()
            )));
        }
        return Ok(args.images.clone());
    }
    if source.image_paths.len() == source.frames.len()
        && source.image_paths.iter().all(|p| p.is_file())
    {
        return Ok(source.image_paths.clone());
    }
    Ok(Vec::new())
}

/// The pictures drawn under frames that have none: one for all frames, or one per frame.
struct Backgrounds<'a> {
    paths: Vec<PathBuf>,
    images: Vec<image::RgbImage>,
    layout: &'a Layout,
    encoder_cfg: Option<VitConfig>,
    scale: u32,
}

impl Backgrounds<'_> {
    fn picture(&self, i: usize) -> Picture {
        let pick = |n: usize| if n == 1 { 0 } else { i };
        let Some(img) = self.images.get(pick(self.images.len())) else {
            return sources::blank_picture((self.layout.rows, self.layout.cols), self.scale);
        };
        let name = self
            .paths
            .get(pick(self.paths.len()))
            .map(|p| p.display().to_string())
            .unwrap_or_default();
        match &self.encoder_cfg {
            Some(cfg) if cfg.grid() == (self.layout.rows, self.layout.cols) => {
                let mut p = sources::encoder_picture(img, cfg, self.scale);
                p.note = format!("{name}: {}", p.note);
                p
            }
            _ => sources::plain_picture(img, self.scale, &name),
        }
    }
}

fn draw_options(args: &MapsRequest) -> DrawOptions {
    DrawOptions {
        alpha: args.alpha,
        upsample: if args.smooth {
            Upsample::Bilinear
        } else {
            Upsample::Nearest
        },
        shared_scale: args.shared_scale,
    }
}

/// Draws and writes the maps of every frame.
pub fn make_maps(args: &MapsRequest) -> Result<MapsReport, MapsError> {
    check_drawing_options(args)?;
    let blob = read_blob(&args.blob).map_err(|e| MapsError::Input(e.to_string()))?;
    let model = Model::from_bytes(blob.as_bytes())
        .map_err(|e| MapsError::Blob(format!("{}: {e}", args.blob.display())))?;
    let kind = MapKind::of(&model)?;
    let c = *model.config();
    let (mut source, encoder_cfg) = open_source(args, &model)?;
    let layout = Layout::new(
        c.tokens,
        args.grid.or(source.grid),
        args.registers.or(source.registers).unwrap_or(0),
    )?;
    let paths = background_paths(args, &source)?;
    let images = paths
        .iter()
        .map(|p| sources::read_image(p))
        .collect::<Result<Vec<_>, _>>()?;
    let backgrounds = Backgrounds {
        paths,
        images,
        layout: &layout,
        encoder_cfg,
        scale: args.scale,
    };

    std::fs::create_dir_all(&args.output).map_err(|e| MapsError::Io {
        path: args.output.clone(),
        message: e.to_string(),
    })?;
    let opts = draw_options(args);
    let mut seen = HashSet::new();
    let mut files = Vec::new();
    let mut maps_per_frame = 0;
    let count = source.frames.len();
    for (i, frame) in source.frames.drain(..).enumerate() {
        let maps = frame
            .payload
            .maps(&model)
            .map_err(|e| MapsError::Input(format!("{}: {e}", frame.name)))?;
        maps_per_frame = maps.count();
        let picture = frame.picture.unwrap_or_else(|| backgrounds.picture(i));
        let drawn = crate::draw(&maps, &layout, &picture, &opts, &frame.name);
        let stem = unique(&frame.name, &mut seen);
        files.extend(crate::write_drawn(&args.output, &stem, &drawn)?);
    }
    Ok(MapsReport {
        frames: count,
        maps_per_frame,
        kind,
        files,
        notes: source.notes,
    })
}
