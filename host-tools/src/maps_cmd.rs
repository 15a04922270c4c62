//! `policy-tools maps`: the projector's maps of images (through a ViT encoder), of a features
//! file, or of a recorded bridge log, drawn over the pictures. See [`crate::maps`].

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use clap::Args;

use crate::commands::read_blob;
use crate::extract_cmd::load_config;
use crate::maps::render::Upsample;
use crate::maps::sources::{self, InputFrames};
use crate::maps::{self, DrawOptions, Layout, MapKind, MapsError, Picture};

#[derive(Args, Debug, Clone)]
pub struct MapsArgs {
    /// The firmware blob (PAP, LPR, PCA or CAP; SAP has no per-patch map).
    #[arg(long)]
    pub blob: PathBuf,
    /// Encoder to run on the images (as `extract`). With --features, only its input geometry is
    /// used, to place the grid on the letterboxed picture.
    #[arg(long)]
    pub encoder: Option<String>,
    /// Encoder checkpoint.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// JSON `VitConfig` overriding the named preset.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Half precision encoder.
    #[arg(long)]
    pub half: bool,
    /// Features already extracted: a .safetensors with `features` (N, P, E), f16 or f32.
    #[arg(long, conflicts_with_all = ["bridge_log", "weights"])]
    pub features: Option<PathBuf>,
    /// A recorded bridge log (raw COBS-framed downlink bytes): its bottleneck frames, and its
    /// feature frames reassembled.
    #[arg(long, conflicts_with_all = ["features", "weights", "encoder"])]
    pub bridge_log: Option<PathBuf>,
    /// Frames of --features to draw: `3`, `0..4`, `2..=5`, comma-separated (default all).
    #[arg(long)]
    pub frames: Option<String>,
    /// Patch grid, rows x columns (`16x16`). Default: the encoder's or the features file's, or
    /// the square root of the patch count.
    #[arg(long, value_parser = maps::parse_grid)]
    pub grid: Option<(usize, usize)>,
    /// Register tokens after the patches. Default: the encoder's or the file's, else 0.
    #[arg(long)]
    pub registers: Option<usize>,
    /// Images: encoded with --encoder; with --features or --bridge-log, the pictures to draw on
    /// (one for every frame, or one per frame).
    pub images: Vec<PathBuf>,
    /// Output folder (created).
    #[arg(short = 'o', long = "output")]
    pub output: PathBuf,
    /// Pictures are drawn at this multiple of the image size.
    #[arg(long, default_value_t = 2)]
    pub scale: u32,
    /// Opacity of the colour over the picture, 0..1.
    #[arg(long, default_value_t = 0.6)]
    pub alpha: f32,
    /// Bilinear between cell centres instead of one colour per patch.
    #[arg(long)]
    pub smooth: bool,
    /// One colour scale for all maps of a frame (default: one per map).
    #[arg(long)]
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

pub fn run(args: &MapsArgs) -> Result<MapsReport, MapsError> {
    if !(args.alpha >= 0.0 && args.alpha <= 1.0) {
        return Err(usage("--alpha must be within 0..1"));
    }
    if args.scale == 0 || args.scale > 16 {
        return Err(usage("--scale must be within 1..16"));
    }
    let blob = read_blob(&args.blob).map_err(|e| MapsError::Blob(e.to_string()))?;
    let model = policy_core::Model::from_bytes(blob.as_bytes())
        .map_err(|e| MapsError::Blob(format!("{}: {e}", args.blob.display())))?;
    let kind = MapKind::of(&model)?;
    let c = *model.config();
    let frames = args
        .frames
        .as_deref()
        .map(sources::parse_frames)
        .transpose()
        .map_err(MapsError::Usage)?;

    // The geometry of an encoder named alongside --features, without its weights.
    let mut encoder_cfg = None;
    let mut source: InputFrames = if let Some(path) = &args.features {
        if let Some(name) = &args.encoder {
            encoder_cfg = Some(load_config(name, args.config.as_deref())?);
        }
        sources::from_features_file(path, frames.as_deref(), c.tokens, c.embed_dim)?
    } else if let Some(path) = &args.bridge_log {
        if frames.is_some() {
            return Err(usage("--frames applies to --features"));
        }
        sources::from_bridge_log(path, &model)?
    } else {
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
        let cfg = load_config(name, args.config.as_deref())?;
        let (rows, cols) = cfg.grid();
        let tokens = rows * cols + cfg.num_registers;
        if (tokens, cfg.embed_dim) != (c.tokens, c.embed_dim) {
            return Err(MapsError::Input(format!(
                "encoder {name} emits {tokens} tokens ({rows}x{cols} patches + {} registers) of \
                 {}, the blob expects {} tokens of {}",
                cfg.num_registers, cfg.embed_dim, c.tokens, c.embed_dim
            )));
        }
        sources::from_images(cfg, weights, args.half, &args.images, args.scale)?
    };

    let layout = Layout::new(
        c.tokens,
        args.grid.or(source.grid),
        args.registers.or(source.registers).unwrap_or(0),
    )?;

    // Pictures for sources that have none: the images given, else the ones a features file
    // names (when they can still be read), else a grey canvas.
    let needs_picture = source.frames.iter().any(|f| f.picture.is_none());
    let backgrounds: Vec<PathBuf> = if !needs_picture {
        Vec::new()
    } else if !args.images.is_empty() {
        if args.images.len() != 1 && args.images.len() != source.frames.len() {
            return Err(usage(&format!(
                "{} images for {} frames: give one picture for all, or one per frame",
                args.images.len(),
                source.frames.len()
            )));
        }
        args.images.clone()
    } else if source.image_paths.len() == source.frames.len()
        && source.image_paths.iter().all(|p| p.is_file())
    {
        source.image_paths.clone()
    } else {
        Vec::new()
    };
    let mut loaded: Vec<image::RgbImage> = Vec::new();
    for p in &backgrounds {
        loaded.push(sources::read_image(p)?);
    }
    let picture_for = |i: usize| -> Picture {
        let Some(img) = loaded.get(if loaded.len() == 1 { 0 } else { i }) else {
            return sources::blank_picture((layout.rows, layout.cols), args.scale);
        };
        let name = backgrounds
            .get(if backgrounds.len() == 1 { 0 } else { i })
            .map(|p| p.display().to_string())
            .unwrap_or_default();
        match &encoder_cfg {
            Some(cfg) if cfg.grid() == (layout.rows, layout.cols) => {
                let mut p = sources::encoder_picture(img, cfg, args.scale);
                p.note = format!("{name}: {}", p.note);
                p
            }
            _ => sources::plain_picture(img, args.scale, &name),
        }
    };

    std::fs::create_dir_all(&args.output).map_err(|e| MapsError::Io {
        path: args.output.clone(),
        message: e.to_string(),
    })?;
    let opts = DrawOptions {
        alpha: args.alpha,
        upsample: if args.smooth {
            Upsample::Bilinear
        } else {
            Upsample::Nearest
        },
        shared_scale: args.shared_scale,
    };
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
        let picture = frame.picture.unwrap_or_else(|| picture_for(i));
        let drawn = maps::draw(&maps, &layout, &picture, &opts, &frame.name);
        let stem = unique(&frame.name, &mut seen);
        files.extend(maps::write_drawn(&args.output, &stem, &drawn)?);
    }
    Ok(MapsReport {
        frames: count,
        maps_per_frame,
        kind,
        files,
        notes: source.notes,
    })
}

/// The CLI entry: runs and prints what was written.
pub fn run_cli(args: &MapsArgs) -> Result<(), MapsError> {
    let report = run(args)?;
    for n in &report.notes {
        println!("{n}");
    }
    println!(
        "{} frame(s), {} map(s) each ({}): {} files in {}",
        report.frames,
        report.maps_per_frame,
        report.kind.describe(),
        report.files.len(),
        display(&args.output)
    );
    Ok(())
}

fn display(p: &Path) -> String {
    p.display().to_string()
}
