//! `policy-tools extract`: dense ViT features of images or folders of images, written to a
//! `.safetensors` file (see `vit::extract`), with a progress bar.

use std::path::PathBuf;

use vit::extract::{extract, ExtractError, ExtractRequest, Progress};

#[derive(clap::Args, Debug, Clone)]
pub struct ExtractArgs {
    /// Encoder name (e.g. dinov2-vitb14, dinov2-vitb14-reg, dune-vitb14, vc1-vitb16,
    /// dinov3-vitb16, radio-v2.5-b16).
    #[arg(long)]
    pub encoder: String,
    /// Checkpoint: .safetensors, or a PyTorch .pth/.pt/.bin, in the family's original, timm or
    /// transformers layout.
    #[arg(long)]
    pub weights: PathBuf,
    /// JSON `VitConfig` overriding the named preset (other sizes, other interpolation); the
    /// encoder's name must then be a preset or start with the config's family (`dinov2-...`).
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

fn progress_bar(images: usize) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(images as u64);
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{bar:40} {pos}/{len} images {elapsed_precise} eta {eta}",
    ) {
        bar.set_style(style);
    }
    bar
}

/// Writes the features of every readable image; the unreadable ones make it an error
/// ([`ExtractError::UnreadableImages`]) after the file is written.
pub fn run(args: &ExtractArgs) -> Result<(), ExtractError> {
    let req = ExtractRequest {
        encoder: args.encoder.clone(),
        weights: args.weights.clone(),
        config: args.config.clone(),
        inputs: args.inputs.clone(),
        output: args.output.clone(),
        batch_size: args.batch_size,
        half: args.half,
    };
    let mut bar = None;
    let written = extract(&req, |p| match p {
        Progress::Loaded { encoder, images } => {
            eprintln!(
                "{} layout; position table: {}",
                encoder.layout(),
                encoder.pos_rule()
            );
            bar = Some(progress_bar(images));
        }
        Progress::Images(n) => {
            if let Some(b) = &bar {
                b.inc(n as u64);
            }
        }
        Progress::Written(w) => {
            if let Some(b) = bar.take() {
                b.finish_and_clear();
            }
            let (rows, cols) = w.grid;
            println!(
                "wrote {} frame(s) x {} tokens ({rows}x{cols} patches + {} registers) x {} \
                 {} features, and {} summary token(s) per frame, to {}",
                w.frames,
                w.tokens,
                w.registers,
                w.embed_dim,
                if args.half { "f16" } else { "f32" },
                w.summary_tokens,
                args.output.display()
            );
        }
    });
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    written.map(|_| ())
}
