//! `policy-tools extract`: dense ViT features of images or folders of images, written to a
//! `.safetensors` file (see [`crate::extract`]), with a progress bar.

use std::path::PathBuf;

use candle_core::DType;

use crate::extract::{
    collect_images, decode_batch, encoder_config, explain_load_error, ExtractError, FeatureFile,
};
use crate::vit::{Preprocess, VitConfig, VitEncoder, VitError};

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
    let cfg: VitConfig = encoder_config(&args.encoder, args.config.as_deref())?;
    let files = collect_images(&args.inputs)?;
    if args.weights.is_dir() {
        return Err(ExtractError::Vit(VitError::Checkpoint {
            path: args.weights.clone(),
            message: "is a directory, expected a checkpoint file".into(),
        }));
    }
    let dtype = if args.half { DType::F16 } else { DType::F32 };
    let encoder = VitEncoder::load(cfg.clone(), &args.weights, dtype)
        .map_err(|e| explain_load_error(e, &args.weights, &args.encoder, &cfg))?;
    eprintln!(
        "{} layout; position table: {}",
        encoder.layout(),
        encoder.pos_rule()
    );
    // The encoder's config: RADIO's mean and std come from its checkpoint.
    let cfg = encoder.config().clone();
    let pre = Preprocess {
        size: cfg.input_size,
        mean: cfg.mean,
        std: cfg.std,
    };

    let bar = progress_bar(files.len());
    let mut failures: Vec<(PathBuf, String)> = Vec::new();
    let mut file = FeatureFile::new(args.half);
    for chunk in files.chunks(args.batch_size.max(1)) {
        if let Some((x, names)) = decode_batch(chunk, &pre, &mut failures)? {
            file.push(&encoder.forward(&x)?, names)?;
        }
        bar.inc(chunk.len() as u64);
    }
    bar.finish_and_clear();

    if file.images().is_empty() {
        return Err(ExtractError::NoneReadable {
            output: args.output.clone(),
            failures,
        });
    }
    let failed: Vec<PathBuf> = failures.iter().map(|(p, _)| p.clone()).collect();
    file.write(&args.output, &args.encoder, &cfg, &failed)?;
    if let Some((tokens, summary, (rows, cols))) = file.shape() {
        println!(
            "wrote {} frame(s) x {tokens} tokens ({rows}x{cols} patches + {} registers) x {} \
             {} features, and {summary} summary token(s) per frame, to {}",
            file.images().len(),
            cfg.num_registers,
            cfg.embed_dim,
            if args.half { "f16" } else { "f32" },
            args.output.display()
        );
    }
    if !failures.is_empty() {
        return Err(ExtractError::UnreadableImages {
            written: file.images().len(),
            output: args.output.clone(),
            failures,
        });
    }
    Ok(())
}
