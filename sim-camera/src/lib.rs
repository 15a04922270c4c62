//! # sim-camera
//!
//! The RGB path of the simulation: each agent step the sim renders the egocentric view, and
//! this sends it through the same candle ViT and preprocessing as `policy-tools extract`
//! (f32 forward, then f16 for the link, as the paper's host ships half-precision features),
//! as the P x E frame the blob's projector expects.

use std::path::Path;
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use half::f16;
use image::RgbImage;
use policy_core::Model;
use sim::deployed::{Capture, FeatureSource};
use sim::plant::Plant;
use sim::view::{render, textures::Textures};

use vit::bench::random_checkpoint;
use vit::cpu_time::process_cpu_seconds;
use vit::extract::{encoder_config, explain_load_error, ExtractError};
use vit::{map_checkpoint, Preprocess, VitEncoder, VitError};

pub struct ViewEncoder {
    encoder: VitEncoder,
    pre: Preprocess,
    /// Tokens per frame (patches + registers).
    tokens: usize,
    /// Whether the host runs the projector to the bottleneck (`drive`'s paper split).
    host_bottleneck: bool,
    /// The process CPU seconds [`Self::forward_counted`]'s passes took, and how many.
    cpu_seconds: f64,
    forwards: u64,
}

impl ViewEncoder {
    /// The encoder `name` (a preset, or with `config` a JSON `VitConfig`) with `weights`.
    pub fn load(name: &str, weights: &Path, config: Option<&Path>) -> Result<Self, ExtractError> {
        let cfg = encoder_config(name, config)?;
        let encoder = VitEncoder::load(cfg.clone(), weights, DType::F32)
            .map_err(|e| explain_load_error(e, weights, name, &cfg))?;
        Ok(Self::of(encoder))
    }

    /// The encoder `name` with random weights (candle's generator, not seeded: for timing
    /// the architecture, as `bench-vit` does; no weights can be downloaded here).
    pub fn random(name: &str, config: Option<&Path>) -> Result<Self, ExtractError> {
        let cfg = encoder_config(name, config)?;
        let params = map_checkpoint(random_checkpoint(&cfg)?, &cfg)?;
        Ok(Self::of(VitEncoder::from_params(cfg, params, DType::F32)?))
    }

    fn of(encoder: VitEncoder) -> Self {
        let cfg = encoder.config().clone();
        let p = cfg.patch_size.max(1);
        let [h, w] = cfg.input_size;
        ViewEncoder {
            pre: Preprocess {
                size: cfg.input_size,
                mean: cfg.mean,
                std: cfg.std,
            },
            tokens: (h / p) * (w / p) + cfg.num_registers,
            encoder,
            host_bottleneck: false,
            cpu_seconds: 0.0,
            forwards: 0,
        }
    }

    /// Sends the projector's bottleneck computed on the host instead of the features.
    pub fn with_host_bottleneck(mut self, on: bool) -> Self {
        self.host_bottleneck = on;
        self
    }

    /// The resize and normalisation to the encoder's input (as `extract` applies it).
    pub fn preprocessor(&self) -> &Preprocess {
        &self.pre
    }

    /// The encoder's config.
    pub fn config(&self) -> &vit::VitConfig {
        self.encoder.config()
    }

    /// Refuses a blob whose projector expects another frame than this encoder gives.
    pub fn check(&self, model: &Model<'_>) -> Result<(), String> {
        let (c, e) = (model.config(), self.encoder.config().embed_dim);
        if (c.tokens, c.embed_dim) != (self.tokens, e) {
            return Err(format!(
                "the blob expects {} tokens x {} per frame, the encoder gives {} x {e} \
                 (patches of its {:?} input + {} registers)",
                c.tokens,
                c.embed_dim,
                self.tokens,
                self.encoder.config().input_size,
                self.encoder.config().num_registers
            ));
        }
        Ok(())
    }

    /// The features of one image: `(P + R) x E` little-endian f16, patches then registers.
    pub fn encode(&self, img: &RgbImage) -> Result<Vec<u8>, VitError> {
        self.forward(self.preprocess(img)?)
    }

    /// One image resized and normalised to the encoder's `(3, H, W)` input.
    pub fn preprocess(&self, img: &RgbImage) -> Result<Vec<f32>, VitError> {
        let (w, h) = img.dimensions();
        self.pre.apply(img.as_raw(), h as usize, w as usize)
    }

    /// The ViT on one preprocessed `(3, H, W)` input: the features as [`Self::encode`] gives.
    pub fn forward(&self, pixels: Vec<f32>) -> Result<Vec<u8>, VitError> {
        let [ih, iw] = self.pre.size;
        let x = Tensor::from_vec(pixels, (1, 3, ih, iw), &Device::Cpu)?;
        let out = self.encoder.forward(&x)?;
        let values = out
            .features
            .flatten_all()?
            .to_dtype(DType::F32)?
            .to_vec1::<f32>()?;
        Ok(values
            .iter()
            .flat_map(|&v| f16::from_f32(v).to_le_bytes())
            .collect())
    }
}

impl ViewEncoder {
    /// [`Self::forward`], its process CPU time counted (on a machine shared with other work,
    /// the fairer measure of what the pass costs: waiting for a core is not work). The loop
    /// runs nothing else meanwhile, so the process's time is the pass's.
    pub fn forward_counted(&mut self, pixels: Vec<f32>) -> Result<Vec<u8>, VitError> {
        let before = process_cpu_seconds();
        let out = self.forward(pixels);
        if let (Some(a), Some(b)) = (before, process_cpu_seconds()) {
            self.cpu_seconds += b - a;
            self.forwards += 1;
        }
        out
    }

    /// The mean process CPU ms of the counted passes (the clock's 10 ms ticks average out
    /// over many), and their count.
    pub fn cpu_per_forward_ms(&self) -> Option<(f64, u64)> {
        (self.forwards > 0).then(|| (self.cpu_seconds * 1e3 / self.forwards as f64, self.forwards))
    }
}

/// The view from the robot's true pose, in its world's textures.
pub fn view_of(plant: &Plant<'_>) -> RgbImage {
    render(
        &plant.world.grid,
        &plant.robot.pose,
        &plant.config().camera,
        &Textures::for_world(&plant.world.name),
    )
}

impl FeatureSource for ViewEncoder {
    fn features(&mut self, plant: &Plant<'_>, _frame: u32) -> Result<Vec<u8>, String> {
        self.encode(&view_of(plant)).map_err(|e| e.to_string())
    }

    /// The render, the preprocessing and the ViT timed apart; the frame shown to the recorder.
    fn features_at(
        &mut self,
        plant: &Plant<'_>,
        frame: u32,
        at: &mut Capture<'_>,
    ) -> Result<Vec<u8>, String> {
        let t0 = Instant::now();
        let img = view_of(plant);
        let t1 = Instant::now();
        at.stages.camera.push(t1 - t0);
        at.observer
            .camera(at.t_us, frame, img.as_raw(), img.width(), img.height());
        let t2 = Instant::now();
        let pixels = self.preprocess(&img).map_err(|e| e.to_string())?;
        let t3 = Instant::now();
        at.stages.preprocess.push(t3 - t2);
        let features = self.forward_counted(pixels).map_err(|e| e.to_string())?;
        at.stages.vit.push(t3.elapsed());
        Ok(features)
    }

    fn host_bottleneck(&self) -> bool {
        self.host_bottleneck
    }
}
