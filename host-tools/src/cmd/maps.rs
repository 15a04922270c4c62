//! `policy-tools maps`: the projector's maps drawn over the pictures (see `attention_maps`).

use std::path::{Path, PathBuf};

use attention_maps::request::{make_maps, MapsRequest};
use attention_maps::MapsError;
use clap::Args;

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
    /// An RGB recording (`drive --sim --encoder ... --record`, `sim --encoder ... --record`):
    /// its `/camera` frames, written as PNGs under OUTPUT/frames and encoded with --encoder.
    #[arg(long, conflicts_with_all = ["features", "bridge_log", "images"], requires = "encoder")]
    pub recording: Option<PathBuf>,
    /// Frames of --features to draw: `3`, `0..4`, `2..=5`, comma-separated (default all).
    #[arg(long)]
    pub frames: Option<String>,
    /// Patch grid, rows x columns (`16x16`). Default: the encoder's or the features file's, or
    /// the square root of the patch count.
    #[arg(long, value_parser = attention_maps::parse_grid)]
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

impl MapsArgs {
    fn request(&self, images: Vec<PathBuf>) -> MapsRequest {
        MapsRequest {
            blob: self.blob.clone(),
            encoder: self.encoder.clone(),
            weights: self.weights.clone(),
            config: self.config.clone(),
            half: self.half,
            features: self.features.clone(),
            bridge_log: self.bridge_log.clone(),
            frames: self.frames.clone(),
            grid: self.grid,
            registers: self.registers,
            images,
            output: self.output.clone(),
            scale: self.scale,
            alpha: self.alpha,
            smooth: self.smooth,
            shared_scale: self.shared_scale,
        }
    }
}

/// Makes the maps and prints what was written.
pub fn run(args: &MapsArgs) -> Result<(), MapsError> {
    let images = match &args.recording {
        Some(rec) => recorded_frames(rec, &args.output)?,
        None => args.images.clone(),
    };
    let report = make_maps(&args.request(images))?;
    for n in &report.notes {
        println!("{n}");
    }
    println!(
        "{} frame(s), {} map(s) each ({}): {} files in {}",
        report.frames,
        report.maps_per_frame,
        report.kind.describe(),
        report.files.len(),
        args.output.display()
    );
    Ok(())
}

/// The recording's camera frames as PNGs under `output/frames` (`ep<E>_frame<K>.png`), in the
/// recorded order. A recording without any is a named error.
fn recorded_frames(rec: &Path, output: &Path) -> Result<Vec<PathBuf>, MapsError> {
    let frames = recording::camera_frames(rec).map_err(|e| MapsError::Input(e.to_string()))?;
    if frames.is_empty() {
        return Err(MapsError::Input(format!(
            "{}: no /camera frames (a lidar agent's recording, or one made without --encoder)",
            rec.display()
        )));
    }
    let dir = output.join("frames");
    std::fs::create_dir_all(&dir).map_err(|e| MapsError::Io {
        path: dir.clone(),
        message: e.to_string(),
    })?;
    frames
        .into_iter()
        .map(|f| {
            let path = dir.join(format!("ep{}_frame{:04}.png", f.episode, f.frame));
            let img = image::RgbImage::from_raw(f.width, f.height, f.rgb).ok_or_else(|| {
                MapsError::Input(format!("{}: a frame of the wrong size", rec.display()))
            })?;
            img.save(&path).map_err(|e| MapsError::Io {
                path: path.clone(),
                message: e.to_string(),
            })?;
            Ok(path)
        })
        .collect()
}
