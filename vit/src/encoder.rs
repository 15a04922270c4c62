//! The encoder: patch embedding, prefix tokens, positions, blocks, final norm; and the dense
//! tokens it hands to the projector.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Mutex;

use candle_core::{DType, Device, Tensor};

use crate::block::{Block, LayerNorm, Linear};
use crate::checkpoint_map::map_checkpoint;
use crate::config::{PosInterp, VitConfig};
use crate::error::{Context, Result, VitError};
use crate::layout::Layout;
use crate::params::VitParams;
use crate::pos_embed::PosGrid;
use crate::rope;
use crate::weights_file;

/// What the encoder produces for a batch.
///
/// `features` is `(B, P + R, E)`: the `P = rows * cols` patch tokens in row-major order, then
/// the `R` register tokens (DINOv2-reg and DUNE registers, DINOv3 storage tokens, RADIO
/// registers) in checkpoint order. CLS / summary tokens are not features: they are in
/// `summary`, `(B, C, E)` (C = 1, or RADIO's one per teacher). All tokens are after the final
/// LayerNorm.
pub struct DenseTokens {
    pub features: Tensor,
    pub summary: Tensor,
    pub grid: (usize, usize),
    pub num_registers: usize,
}

pub struct VitEncoder {
    cfg: VitConfig,
    dtype: DType,
    layout: Layout,
    /// Whose rule `cfg.pos_interp` is: the layout's publisher, or "the config".
    pos_rule_source: &'static str,
    patch: Linear,
    /// `(C + R, E)`: CLS/summary tokens (CLS position added) then registers.
    prefix: Tensor,
    pos: Option<PosGrid>,
    rope_periods: Option<Vec<f32>>,
    blocks: Vec<Block>,
    norm: LayerNorm,
    /// RADIO's `(mean, tx^T)` for the patch features.
    feature_normalizer: Option<(Tensor, Tensor)>,
    skipped: Vec<String>,
    pos_cache: Mutex<HashMap<(usize, usize, usize, usize), Tensor>>,
}

fn expect(name: &str, t: &Tensor, dims: &[usize]) -> Result<()> {
    if t.dims() != dims {
        return Err(VitError::Shape {
            name: name.into(),
            expected: format!("{dims:?}"),
            got: t.dims().to_vec(),
        });
    }
    Ok(())
}

impl VitEncoder {
    /// Loads a checkpoint in any supported layout. `dtype` F16 is the paper's half precision
    /// mode (weights and activations f16; LayerNorm and softmax in f32).
    pub fn load(cfg: VitConfig, weights: &Path, dtype: DType) -> Result<Self> {
        cfg.validate()?;
        let map = weights_file::load(weights)?;
        let params = map_checkpoint(map, &cfg)?;
        Self::from_params(cfg, params, dtype)
    }

    pub fn from_params(mut cfg: VitConfig, p: VitParams, dtype: DType) -> Result<Self> {
        if !matches!(dtype, DType::F32 | DType::F16) {
            return Err(VitError::Config(format!(
                "dtype {dtype:?}: only f32 and f16 are supported"
            )));
        }
        let e = cfg.embed_dim;
        let pp = 3 * cfg.patch_size * cfg.patch_size;
        expect("patch embedding weight", &p.patch_w, &[e, pp])?;
        expect("cls token", &p.cls, &[cfg.num_cls_tokens, e])?;
        let patch_b = match p.patch_b {
            Some(b) => {
                expect("patch embedding bias", &b, &[e])?;
                b
            }
            None => Tensor::zeros(e, DType::F32, &Device::Cpu).ctx("zero patch bias")?,
        };
        let mut cls = p.cls;
        if let Some(cp) = &p.cls_pos {
            expect("cls position", cp, &[e])?;
            let first = cls
                .narrow(0, 0, 1)
                .and_then(|c| c.broadcast_add(cp))
                .ctx("cls + pos")?;
            let rest = cls.narrow(0, 1, cfg.num_cls_tokens - 1).ctx("cls rest")?;
            cls = Tensor::cat(&[&first, &rest], 0).ctx("cls cat")?;
        }
        let prefix = match (&p.registers, cfg.num_registers) {
            (_, 0) => cls,
            (Some(r), n) => {
                expect("register tokens", r, &[n, e])?;
                Tensor::cat(&[&cls, r], 0).ctx("prefix cat")?
            }
            (None, n) => {
                return Err(VitError::Config(format!(
                    "config expects {n} registers, checkpoint has none"
                )))
            }
        };
        if let Some(pos) = &p.pos {
            if pos.dim != e {
                return Err(VitError::Shape {
                    name: "pos_embed".into(),
                    expected: format!("(.., {e})"),
                    got: vec![pos.rows * pos.cols, pos.dim],
                });
            }
        }
        let pos_rule_source = if cfg.pos_interp == PosInterp::FromLayout {
            let (rule, source) = p.layout.pos_rule(cfg.family, cfg.num_registers);
            cfg.pos_interp = rule;
            source
        } else {
            "the config"
        };
        if p.pos.is_none() != matches!(cfg.pos_interp, PosInterp::None) {
            return Err(VitError::Config(format!(
                "pos_interp {:?} does not fit a checkpoint with{} a position table",
                cfg.pos_interp,
                if p.pos.is_some() { "" } else { "out" }
            )));
        }
        let rope_periods = match cfg.rope_base {
            Some(base) => {
                let computed = rope::periods(base, cfg.head_dim());
                match p.rope_periods {
                    Some(stored) if stored.len() != computed.len() => {
                        return Err(VitError::Shape {
                            name: "rope_embed.periods".into(),
                            expected: format!("[{}]", computed.len()),
                            got: vec![stored.len()],
                        })
                    }
                    Some(stored) => Some(stored),
                    None => Some(computed),
                }
            }
            None => None,
        };
        let mut blocks = Vec::with_capacity(p.blocks.len());
        for (i, b) in p.blocks.into_iter().enumerate() {
            let name = |n: &str| format!("block {i} {n}");
            expect(&name("norm1.weight"), &b.norm1.0, &[e])?;
            expect(&name("qkv.weight"), &b.qkv.0, &[3 * e, e])?;
            expect(&name("qkv.bias"), &b.qkv.1, &[3 * e])?;
            expect(&name("proj.weight"), &b.proj.0, &[e, e])?;
            let hidden = b.fc1.0.dim(0).ctx("fc1")?;
            expect(&name("fc1.weight"), &b.fc1.0, &[hidden, e])?;
            expect(&name("fc1.bias"), &b.fc1.1, &[hidden])?;
            expect(&name("fc2.weight"), &b.fc2.0, &[e, hidden])?;
            if let Some(g) = &b.ls1 {
                expect(&name("ls1"), g, &[e])?;
            }
            blocks.push(Block::new(b, cfg.num_heads, cfg.layer_norm_eps, dtype)?);
        }
        let feature_normalizer = match p.feature_normalizer {
            Some((mean, tx)) => {
                expect("feature_normalizer.mean", &mean, &[e])?;
                expect("feature_normalizer.tx", &tx, &[e, e])?;
                let tx_t = tx
                    .t()
                    .and_then(|t| t.contiguous())
                    .ctx("feature normalizer")?;
                Some((mean, tx_t))
            }
            None => None,
        };
        if let Some((mean, std)) = p.conditioner {
            cfg.mean = mean;
            cfg.std = std;
        }
        Ok(Self {
            dtype,
            layout: p.layout,
            pos_rule_source,
            patch: Linear::new(
                p.patch_w.to_dtype(dtype).ctx("patch dtype")?,
                patch_b.to_dtype(dtype).ctx("patch dtype")?,
            )?,
            prefix: prefix.to_dtype(dtype).ctx("prefix dtype")?,
            pos: p.pos,
            rope_periods,
            blocks,
            norm: LayerNorm::new(p.norm.0, p.norm.1, cfg.layer_norm_eps)?,
            feature_normalizer,
            skipped: p.skipped,
            pos_cache: Mutex::new(HashMap::new()),
            cfg,
        })
    }

    /// The configuration in force (RADIO's mean/std come from its checkpoint).
    pub fn config(&self) -> &VitConfig {
        &self.cfg
    }

    /// Which published layout the checkpoint was read as.
    pub fn layout(&self) -> Layout {
        self.layout
    }

    /// How the position table is resampled to other grids, and whose rule that is, e.g.
    /// "bicubic to the grid size, antialias off (transformers Dinov2Model)".
    pub fn pos_rule(&self) -> String {
        format!("{} ({})", self.cfg.pos_interp, self.pos_rule_source)
    }

    /// Checkpoint keys that were recognised but not used (teacher heads, mask tokens).
    pub fn skipped_keys(&self) -> &[String] {
        &self.skipped
    }

    pub fn dtype(&self) -> DType {
        self.dtype
    }

    fn positions(&self, grid: (usize, usize), pixels: (usize, usize)) -> Result<Option<Tensor>> {
        let Some(pos) = &self.pos else {
            return Ok(None);
        };
        let key = (grid.0, grid.1, pixels.0, pixels.1);
        let mut cache = self
            .pos_cache
            .lock()
            .map_err(|_| VitError::Config("position cache poisoned".into()))?;
        if let Some(t) = cache.get(&key) {
            return Ok(Some(t.clone()));
        }
        let data = pos.resample(self.cfg.pos_interp, grid, pixels)?;
        let t = Tensor::from_vec(data, (grid.0 * grid.1, pos.dim), &Device::Cpu)
            .and_then(|t| t.to_dtype(self.dtype))
            .ctx("position table")?;
        cache.insert(key, t.clone());
        Ok(Some(t))
    }

    /// `pixels`: normalised `(B, 3, H, W)` f32 images; a remainder below one patch is cut, as
    /// a stride-p convolution does.
    pub fn forward(&self, pixels: &Tensor) -> Result<DenseTokens> {
        let (b, c, h, w) = pixels.dims4().map_err(|_| {
            VitError::Input(format!(
                "expected (B, 3, H, W) images, got {:?}",
                pixels.dims()
            ))
        })?;
        let p = self.cfg.patch_size;
        if c != 3 || h < p || w < p {
            return Err(VitError::Input(format!(
                "images {:?}: need 3 channels and at least {p} x {p} pixels",
                pixels.dims()
            )));
        }
        let (gh, gw) = (h / p, w / p);
        let e = self.cfg.embed_dim;
        let patches = pixels
            .narrow(2, 0, gh * p)
            .and_then(|x| x.narrow(3, 0, gw * p))
            .and_then(|x| x.reshape((b, 3, gh, p, gw, p)))
            .and_then(|x| x.permute((0, 2, 4, 1, 3, 5)))
            .and_then(|x| x.contiguous())
            .and_then(|x| x.reshape((b, gh * gw, 3 * p * p)))
            .and_then(|x| x.to_dtype(self.dtype))
            .ctx("patchify")?;
        let mut patches = self.patch.forward(&patches)?;
        if let Some(pos) = self.positions((gh, gw), (h, w))? {
            patches = patches.broadcast_add(&pos).ctx("add positions")?;
        }
        let n_prefix = self.cfg.num_prefix_tokens();
        let prefix = self
            .prefix
            .unsqueeze(0)
            .and_then(|t| t.broadcast_as((b, n_prefix, e)))
            .ctx("prefix")?;
        let mut x = Tensor::cat(&[&prefix, &patches], 1).ctx("tokens")?;
        let tables = match &self.rope_periods {
            Some(periods) => Some(rope::tables((gh, gw), periods, &Device::Cpu)?),
            None => None,
        };
        for block in &self.blocks {
            x = block.forward(&x, tables.as_ref().map(|t| (t, n_prefix)))?;
        }
        let x = self.norm.forward(&x)?;
        let ncls = self.cfg.num_cls_tokens;
        let summary = x.narrow(1, 0, ncls).ctx("summary tokens")?;
        let regs = x
            .narrow(1, ncls, self.cfg.num_registers)
            .ctx("register tokens")?;
        let mut patch_tokens = x.narrow(1, n_prefix, gh * gw).ctx("patch tokens")?;
        if let Some((mean, tx_t)) = &self.feature_normalizer {
            patch_tokens = patch_tokens
                .to_dtype(DType::F32)
                .and_then(|f| f.broadcast_sub(mean))
                .and_then(|f| f.broadcast_matmul(tx_t))
                .and_then(|f| f.to_dtype(self.dtype))
                .ctx("feature normalizer")?;
        }
        let features = Tensor::cat(&[&patch_tokens, &regs], 1).ctx("features")?;
        Ok(DenseTokens {
            features,
            summary,
            grid: (gh, gw),
            num_registers: self.cfg.num_registers,
        })
    }
}
