//! # sim-camera
//!
//! The RGB path of the simulation: each agent step the sim renders the egocentric view, and
//! this sends it through the same candle ViT and preprocessing as `policy-tools extract`
//! (f32 forward, then f16 for the link, as the paper's host ships half-precision features),
//! as the P x E frame the blob's projector expects.

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use half::f16;
use image::RgbImage;
use policy_core::Model;
use sim::deployed::FeatureSource;
use sim::plant::Plant;
use sim::view::{render, textures::Textures};

use vit::extract::{encoder_config, explain_load_error, ExtractError};
use vit::{Preprocess, VitEncoder, VitError};

pub struct ViewEncoder {
    encoder: VitEncoder,
    pre: Preprocess,
    /// Tokens per frame (patches + registers).
    tokens: usize,
}

impl ViewEncoder {
    /// The encoder `name` (a preset, or with `config` a JSON `VitConfig`) with `weights`.
    pub fn load(name: &str, weights: &Path, config: Option<&Path>) -> Result<Self, ExtractError> {
        let cfg = encoder_config(name, config)?;
        let encoder = VitEncoder::load(cfg.clone(), weights, DType::F32)
            .map_err(|e| explain_load_error(e, weights, name, &cfg))?;
        let cfg = encoder.config().clone();
        let p = cfg.patch_size.max(1);
        let [h, w] = cfg.input_size;
        Ok(ViewEncoder {
            pre: Preprocess {
                size: cfg.input_size,
                mean: cfg.mean,
                std: cfg.std,
            },
            tokens: (h / p) * (w / p) + cfg.num_registers,
            encoder,
        })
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
        let (w, h) = img.dimensions();
        let pixels = self.pre.apply(img.as_raw(), h as usize, w as usize)?;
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
}
