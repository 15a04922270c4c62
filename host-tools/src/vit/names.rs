//! Published checkpoint layouts mapped onto one set of parameters.
//!
//! Layouts: facebookresearch (dinov2, DUNE's encoder, dinov3) and timm, which share block
//! names; HF transformers `Dinov2Model` / `Dinov2WithRegistersModel` and `DINOv3ViTModel`; and
//! RADIO's `radio_model.*` state dict. Every key is either consumed, or skipped because it is
//! known not to feed the dense features (mask tokens, DUNE's teacher projectors, RADIO's
//! adaptors); anything else is an [`VitError::UnknownKeys`] error.

use candle_core::Tensor;

use super::config::{Family, VitConfig};
use super::error::{Context, Result, VitError};
use super::pos_embed::PosGrid;
use super::weights_file::TensorMap;

pub struct BlockParams {
    pub norm1: (Tensor, Tensor),
    /// Fused `(3E, E)` q; k; v projection and its bias.
    pub qkv: (Tensor, Tensor),
    pub proj: (Tensor, Tensor),
    pub ls1: Option<Tensor>,
    pub norm2: (Tensor, Tensor),
    pub fc1: (Tensor, Tensor),
    pub fc2: (Tensor, Tensor),
    pub ls2: Option<Tensor>,
}

pub struct VitParams {
    pub layout: &'static str,
    /// `(E, 3 * p * p)`, flattened as (channel, row, col) like a conv kernel.
    pub patch_w: Tensor,
    pub patch_b: Option<Tensor>,
    /// `(num_cls, E)`.
    pub cls: Tensor,
    /// Position of the CLS token when the checkpoint keeps it apart (dinov2, timm without
    /// `no_embed_class`, HF); timm's `no_embed_class` layout has it folded into `cls`.
    pub cls_pos: Option<Tensor>,
    /// `(num_registers, E)`.
    pub registers: Option<Tensor>,
    pub pos: Option<PosGrid>,
    pub blocks: Vec<BlockParams>,
    pub norm: (Tensor, Tensor),
    /// dinov3's stored `rope_embed.periods`.
    pub rope_periods: Option<Vec<f32>>,
    /// RADIO's input conditioner (mean, std), from the checkpoint.
    pub conditioner: Option<([f32; 3], [f32; 3])>,
    /// RADIO's feature normaliser `(mean (E), tx (E, E))`: patch features become
    /// `(f - mean) tx^T`.
    pub feature_normalizer: Option<(Tensor, Tensor)>,
    /// Keys skipped on purpose (reported, not used).
    pub skipped: Vec<String>,
}

/// Consumes keys; remembers what was asked for and not found.
struct Keys {
    map: TensorMap,
    missing: Vec<String>,
    skipped: Vec<String>,
}

impl Keys {
    fn take(&mut self, name: &str) -> Option<Tensor> {
        self.map.remove(name)
    }
    fn need(&mut self, name: &str) -> Option<Tensor> {
        let t = self.map.remove(name);
        if t.is_none() {
            self.missing.push(name.to_string());
        }
        t
    }
    fn pair(&mut self, prefix: &str) -> Option<(Tensor, Tensor)> {
        let w = self.need(&format!("{prefix}.weight"));
        let b = self.need(&format!("{prefix}.bias"));
        Some((w?, b?))
    }
    fn skip_where(&mut self, pred: impl Fn(&str) -> bool) {
        let names: Vec<String> = self.map.keys().filter(|k| pred(k)).cloned().collect();
        for n in names {
            self.map.remove(&n);
            self.skipped.push(n);
        }
    }
    fn finish(self, layout: &str) -> Result<Vec<String>> {
        if !self.map.is_empty() {
            return Err(VitError::UnknownKeys {
                layout: layout.into(),
                keys: self.map.into_keys().collect(),
            });
        }
        if !self.missing.is_empty() {
            return Err(VitError::MissingKeys {
                layout: layout.into(),
                keys: self.missing,
            });
        }
        Ok(self.skipped)
    }
}

enum Qkv {
    Fused(&'static str),
    Split {
        q: &'static str,
        k: &'static str,
        v: &'static str,
    },
}

struct BlockNames {
    norm1: &'static str,
    qkv: Qkv,
    proj: &'static str,
    ls1: &'static str,
    norm2: &'static str,
    fc1: &'static str,
    fc2: &'static str,
    ls2: &'static str,
}

const TIMM_BLOCK: BlockNames = BlockNames {
    norm1: "norm1",
    qkv: Qkv::Fused("attn.qkv"),
    proj: "attn.proj",
    ls1: "ls1.gamma",
    norm2: "norm2",
    fc1: "mlp.fc1",
    fc2: "mlp.fc2",
    ls2: "ls2.gamma",
};

const HF_DINOV2_BLOCK: BlockNames = BlockNames {
    norm1: "norm1",
    qkv: Qkv::Split {
        q: "attention.attention.query",
        k: "attention.attention.key",
        v: "attention.attention.value",
    },
    proj: "attention.output.dense",
    ls1: "layer_scale1.lambda1",
    norm2: "norm2",
    fc1: "mlp.fc1",
    fc2: "mlp.fc2",
    ls2: "layer_scale2.lambda1",
};

/// transformers 5 renames the published Dinov2 attention names when it loads them.
const HF5_DINOV2_BLOCK: BlockNames = BlockNames {
    qkv: Qkv::Split {
        q: "attention.q_proj",
        k: "attention.k_proj",
        v: "attention.v_proj",
    },
    proj: "attention.o_proj",
    ..HF_DINOV2_BLOCK
};

const HF_DINOV3_BLOCK: BlockNames = BlockNames {
    norm1: "norm1",
    qkv: Qkv::Split {
        q: "attention.q_proj",
        k: "attention.k_proj",
        v: "attention.v_proj",
    },
    proj: "attention.o_proj",
    ls1: "layer_scale1.lambda1",
    norm2: "norm2",
    fc1: "mlp.up_proj",
    fc2: "mlp.down_proj",
    ls2: "layer_scale2.lambda1",
};

fn take_blocks(
    keys: &mut Keys,
    cfg: &VitConfig,
    prefix: &str,
    names: &BlockNames,
) -> Result<Option<Vec<BlockParams>>> {
    let mut blocks = Vec::with_capacity(cfg.depth);
    let mut complete = true;
    for i in 0..cfg.depth {
        let p = format!("{prefix}{i}.");
        let norm1 = keys.pair(&format!("{p}{}", names.norm1));
        let qkv = match names.qkv {
            Qkv::Fused(n) => {
                let w = keys.need(&format!("{p}{n}.weight"));
                let b = keys.need(&format!("{p}{n}.bias"));
                // dinov3 zeroes the key bias through a stored mask (`LinearKMaskedBias`).
                let b = match (b, keys.take(&format!("{p}{n}.bias_mask"))) {
                    (Some(b), Some(m)) => Some(b.mul(&m).ctx("qkv.bias * bias_mask")?),
                    (b, _) => b,
                };
                w.zip(b)
            }
            Qkv::Split { q, k, v } => {
                let ws: Vec<Option<Tensor>> = [q, k, v]
                    .iter()
                    .map(|n| keys.need(&format!("{p}{n}.weight")))
                    .collect();
                let qb = keys.need(&format!("{p}{q}.bias"));
                // DINOv3 has no key bias at all (`key_bias=False`); dinov2 has one.
                let kb = if cfg.family == Family::Dinov3 {
                    keys.take(&format!("{p}{k}.bias"))
                } else {
                    keys.need(&format!("{p}{k}.bias"))
                };
                let vb = keys.need(&format!("{p}{v}.bias"));
                match (ws[0].clone(), ws[1].clone(), ws[2].clone(), qb, vb) {
                    (Some(qw), Some(kw), Some(vw), Some(qb), Some(vb)) => {
                        let kb = match kb {
                            Some(kb) => kb,
                            None => qb.zeros_like().ctx("zero key bias")?,
                        };
                        Some((
                            Tensor::cat(&[&qw, &kw, &vw], 0).ctx("fuse q,k,v weights")?,
                            Tensor::cat(&[&qb, &kb, &vb], 0).ctx("fuse q,k,v biases")?,
                        ))
                    }
                    _ => None,
                }
            }
        };
        let proj = keys.pair(&format!("{p}{}", names.proj));
        let (ls1, ls2) = if cfg.layer_scale {
            (
                keys.need(&format!("{p}{}", names.ls1)),
                keys.need(&format!("{p}{}", names.ls2)),
            )
        } else {
            (None, None)
        };
        let norm2 = keys.pair(&format!("{p}{}", names.norm2));
        let fc1 = keys.pair(&format!("{p}{}", names.fc1));
        let fc2 = keys.pair(&format!("{p}{}", names.fc2));
        match (norm1, qkv, proj, norm2, fc1, fc2) {
            (Some(norm1), Some(qkv), Some(proj), Some(norm2), Some(fc1), Some(fc2))
                if !cfg.layer_scale || (ls1.is_some() && ls2.is_some()) =>
            {
                blocks.push(BlockParams {
                    norm1,
                    qkv,
                    proj,
                    ls1,
                    norm2,
                    fc1,
                    fc2,
                    ls2,
                })
            }
            _ => complete = false,
        }
    }
    Ok(complete.then_some(blocks))
}

/// `(1, n, E)` or `(n, E)` tokens as `(n, E)`.
fn tokens2d(name: &str, t: Tensor, e: usize) -> Result<Tensor> {
    let dims = t.dims().to_vec();
    let n = match dims.as_slice() {
        [1, n, d] | [n, d] if *d == e => *n,
        [1, d] if *d == e => 1,
        _ => {
            return Err(VitError::Shape {
                name: name.into(),
                expected: format!("(1, n, {e})"),
                got: dims,
            })
        }
    };
    t.reshape((n, e)).ctx(name)
}

fn flatten_patch(name: &str, t: Tensor, cfg: &VitConfig) -> Result<Tensor> {
    let (e, p) = (cfg.embed_dim, cfg.patch_size);
    let dims = t.dims().to_vec();
    let ok = dims == [e, 3, p, p] || dims == [e, 3 * p * p];
    if !ok {
        return Err(VitError::Shape {
            name: name.into(),
            expected: format!("({e}, 3, {p}, {p}) or ({e}, {})", 3 * p * p),
            got: dims,
        });
    }
    t.reshape((e, 3 * p * p)).ctx(name)
}

/// Splits a `(1, T, E)` table into an optional CLS position and a square grid.
fn split_pos(name: &str, t: Tensor, e: usize) -> Result<(Option<Tensor>, PosGrid)> {
    let t = tokens2d(name, t, e)?;
    let n = t.dim(0).ctx(name)?;
    let isqrt = |v: usize| -> Option<usize> {
        let r = (v as f64).sqrt().round() as usize;
        (r * r == v).then_some(r)
    };
    let (cls_pos, grid, side) = if let Some(side) = isqrt(n) {
        (None, t, side)
    } else if let Some(side) = n.checked_sub(1).and_then(isqrt) {
        (
            Some(t.get(0).ctx(name)?),
            t.narrow(0, 1, n - 1).ctx(name)?,
            side,
        )
    } else {
        return Err(VitError::Shape {
            name: name.into(),
            expected: "a square grid, optionally after one CLS position".into(),
            got: vec![n, e],
        });
    };
    let data = grid
        .flatten_all()
        .and_then(|g| g.to_vec1::<f32>())
        .ctx(name)?;
    Ok((
        cls_pos,
        PosGrid {
            rows: side,
            cols: side,
            dim: e,
            data,
        },
    ))
}

const WRAPPER_PREFIXES: &[&str] = &[
    "module.encoder.",
    "module.",
    "encoder.",
    "backbone.",
    "model.",
    "dinov2.",
    "",
];
/// Keys outside the encoder that published checkpoints carry next to it.
const NON_ENCODER_PREFIXES: &[&str] = &[
    "projectors.",
    "teacher_norms.",
    "module.projectors.",
    "module.teacher_norms.",
];

fn strip_wrapper(map: TensorMap, probe: &[&str]) -> (TensorMap, Vec<String>) {
    let prefix = WRAPPER_PREFIXES
        .iter()
        .find(|p| probe.iter().any(|k| map.contains_key(&format!("{p}{k}"))))
        .copied()
        .unwrap_or("");
    let mut out = TensorMap::new();
    let mut outside = Vec::new();
    for (k, v) in map {
        match k.strip_prefix(prefix) {
            Some(s) => {
                out.insert(s.to_string(), v);
            }
            None => {
                outside.push(k.clone());
                out.insert(k, v);
            }
        }
    }
    (out, outside)
}

pub fn map_checkpoint(map: TensorMap, cfg: &VitConfig) -> Result<VitParams> {
    if cfg.family == Family::Radio {
        return map_radio(map, cfg);
    }
    let probes = [
        "patch_embed.proj.weight",
        "embeddings.patch_embeddings.projection.weight",
        "embeddings.patch_embeddings.weight",
    ];
    let (map, _) = strip_wrapper(map, &probes);
    let mut keys = Keys {
        map,
        missing: vec![],
        skipped: vec![],
    };
    keys.skip_where(|k| NON_ENCODER_PREFIXES.iter().any(|p| k.starts_with(p)));
    let e = cfg.embed_dim;
    let hf_dinov2 = keys.map.contains_key(probes[1]);
    let hf_dinov3 = keys.map.contains_key(probes[2]);

    let (layout, patch, cls, regs, pos, norm, blocks_prefix, block_names) =
        if hf_dinov2 || hf_dinov3 {
            keys.skip_where(|k| k == "embeddings.mask_token");
            let patch = if hf_dinov2 {
                "embeddings.patch_embeddings.projection"
            } else {
                "embeddings.patch_embeddings"
            };
            let (layout, prefix, names, norm) = if hf_dinov2 {
                if keys
                    .map
                    .contains_key("encoder.layer.0.attention.q_proj.weight")
                {
                    (
                        "transformers 5 Dinov2",
                        "encoder.layer.",
                        HF5_DINOV2_BLOCK,
                        "layernorm",
                    )
                } else {
                    (
                        "transformers Dinov2",
                        "encoder.layer.",
                        HF_DINOV2_BLOCK,
                        "layernorm",
                    )
                }
            } else if keys.map.contains_key("model.layer.0.norm1.weight") {
                // transformers 5 nests the layers under `model.`; the hub files do not.
                (
                    "transformers 5 DINOv3ViT",
                    "model.layer.",
                    HF_DINOV3_BLOCK,
                    "norm",
                )
            } else {
                ("transformers DINOv3ViT", "layer.", HF_DINOV3_BLOCK, "norm")
            };
            (
                layout,
                patch,
                "embeddings.cls_token",
                "embeddings.register_tokens",
                "embeddings.position_embeddings",
                norm,
                prefix,
                names,
            )
        } else {
            // MAE checkpoints (VC-1) keep the pre-training decoder next to the encoder.
            keys.skip_where(|k| {
                k == "mask_token" || (cfg.family == Family::Vc1 && k.starts_with("decoder"))
            });
            let regs = ["register_tokens", "reg_token", "storage_tokens"]
                .into_iter()
                .find(|n| keys.map.contains_key(*n))
                .unwrap_or(match cfg.family {
                    Family::Dinov3 => "storage_tokens",
                    _ => "register_tokens",
                });
            let has_mask_token = keys.skipped.iter().any(|k| k == "mask_token");
            let layout = match regs {
                "reg_token" => "timm",
                _ if cfg.family == Family::Vc1 => "timm (MAE)",
                // Without registers timm keeps dinov2's names; only the mask token tells them apart.
                _ if has_mask_token => "facebookresearch",
                _ => "facebookresearch / timm",
            };
            (
                layout,
                "patch_embed.proj",
                "cls_token",
                regs,
                "pos_embed",
                "norm",
                "blocks.",
                TIMM_BLOCK,
            )
        };

    let patch_w = keys.need(&format!("{patch}.weight"));
    let patch_b = keys.take(&format!("{patch}.bias"));
    let cls = keys.need(cls);
    let registers = if cfg.num_registers > 0 {
        keys.need(regs)
    } else {
        None
    };
    let pos = if cfg.rope_base.is_none() {
        keys.need(pos)
    } else {
        None
    };
    let rope_periods = keys.take("rope_embed.periods");
    let norm = keys.pair(norm);
    let blocks = take_blocks(&mut keys, cfg, blocks_prefix, &block_names)?;
    let skipped = keys.finish(layout)?;
    // `finish` returned Ok: nothing required is missing.
    let (Some(patch_w), Some(cls), Some(norm), Some(blocks)) = (patch_w, cls, norm, blocks) else {
        return Err(VitError::MissingKeys {
            layout: layout.into(),
            keys: vec!["(incomplete block)".into()],
        });
    };
    let (cls_pos, pos) = match pos {
        Some(p) => {
            let (c, g) = split_pos(pos_name(layout), p, e)?;
            (c, Some(g))
        }
        None => (None, None),
    };
    let rope_periods = rope_periods
        .map(|p| p.flatten_all().and_then(|p| p.to_vec1::<f32>()))
        .transpose()
        .ctx("rope_embed.periods")?;
    Ok(VitParams {
        layout,
        patch_w: flatten_patch(&format!("{patch}.weight"), patch_w, cfg)?,
        patch_b,
        cls: tokens2d("cls_token", cls, e)?,
        cls_pos,
        registers: registers.map(|r| tokens2d(regs, r, e)).transpose()?,
        pos,
        blocks,
        norm,
        rope_periods,
        conditioner: None,
        feature_normalizer: None,
        skipped,
    })
}

fn pos_name(layout: &str) -> &'static str {
    if layout.starts_with("transformers") {
        "embeddings.position_embeddings"
    } else {
        "pos_embed"
    }
}

fn rgb(name: &str, t: Tensor) -> Result<[f32; 3]> {
    let v = t.flatten_all().and_then(|t| t.to_vec1::<f32>()).ctx(name)?;
    <[f32; 3]>::try_from(v.as_slice()).map_err(|_| VitError::Shape {
        name: name.into(),
        expected: "3 values".into(),
        got: t.dims().to_vec(),
    })
}

/// RADIO's state dict (`radio_model.` prefix optional): timm blocks under `model.`, a CPE patch
/// generator, and the input conditioner.
fn map_radio(map: TensorMap, cfg: &VitConfig) -> Result<VitParams> {
    let layout = "RADIO";
    let mut stripped = TensorMap::new();
    for (k, v) in map {
        let k = k
            .strip_prefix("radio_model.")
            .map(str::to_string)
            .unwrap_or(k);
        // torch.hub's `.pth.tar` names the backbone `base_model.`; the HF repo `model.`.
        let k = match k.strip_prefix("base_model.") {
            Some(rest) => format!("model.{rest}"),
            None => k,
        };
        stripped.insert(k, v);
    }
    let mut keys = Keys {
        map: stripped,
        missing: vec![],
        skipped: vec![],
    };
    // Teacher adaptors and intermediate-layer normalisers do not touch the final features.
    keys.skip_where(|k| {
        [
            "adaptors.",
            "_heads.",
            "_feature_projections.",
            "_intermediate_feature_normalizer.",
            "inter_feature_normalizer.",
        ]
        .iter()
        .any(|p| k.starts_with(p))
            || k == "summary_idxs"
    });
    let e = cfg.embed_dim;
    let patch_w = keys.need("model.patch_generator.embedder.weight");
    let patch_b = keys.take("model.patch_generator.embedder.bias");
    let tokens = keys.need("model.patch_generator.cls_token.token");
    let pos = keys.need("model.patch_generator.pos_embed");
    let mean = keys.take("input_conditioner.norm_mean");
    let std = keys.take("input_conditioner.norm_std");
    let norm = keys.pair("model.norm");
    // RADIO's optional FeatureNormalizer, applied to the patch features only.
    let fnorm = ["_feature_normalizer.", "feature_normalizer."]
        .iter()
        .find(|p| keys.map.contains_key(&format!("{p}mean")))
        .map(|p| p.to_string());
    let feature_normalizer = match fnorm {
        Some(p) => keys
            .need(&format!("{p}mean"))
            .zip(keys.need(&format!("{p}tx"))),
        None => None,
    };
    let blocks = take_blocks(&mut keys, cfg, "model.blocks.", &TIMM_BLOCK)?;
    let skipped = keys.finish(layout)?;
    let (Some(patch_w), Some(tokens), Some(pos), Some(norm), Some(blocks)) =
        (patch_w, tokens, pos, norm, blocks)
    else {
        return Err(VitError::MissingKeys {
            layout: layout.into(),
            keys: vec!["(incomplete block)".into()],
        });
    };
    let tokens = tokens2d("model.patch_generator.cls_token.token", tokens, e)?;
    let n = tokens.dim(0).ctx("cls_token.token")?;
    if n != cfg.num_prefix_tokens() {
        return Err(VitError::Shape {
            name: "model.patch_generator.cls_token.token".into(),
            expected: format!(
                "({} summary + {} registers, {e})",
                cfg.num_cls_tokens, cfg.num_registers
            ),
            got: vec![n, e],
        });
    }
    let cls = tokens
        .narrow(0, 0, cfg.num_cls_tokens)
        .ctx("summary tokens")?;
    let registers = (cfg.num_registers > 0)
        .then(|| tokens.narrow(0, cfg.num_cls_tokens, cfg.num_registers))
        .transpose()
        .ctx("register tokens")?;
    let (cls_pos, pos) = split_pos("model.patch_generator.pos_embed", pos, e)?;
    if cls_pos.is_some() {
        return Err(VitError::Shape {
            name: "model.patch_generator.pos_embed".into(),
            expected: "a square grid (CPE)".into(),
            got: vec![pos.rows * pos.cols + 1, e],
        });
    }
    let conditioner = match (mean, std) {
        (Some(m), Some(s)) => Some((
            rgb("input_conditioner.norm_mean", m)?,
            rgb("input_conditioner.norm_std", s)?,
        )),
        _ => None,
    };
    Ok(VitParams {
        layout,
        patch_w: flatten_patch("model.patch_generator.embedder.weight", patch_w, cfg)?,
        patch_b,
        cls,
        cls_pos: None,
        registers,
        pos: Some(pos),
        blocks,
        norm,
        rope_periods: None,
        conditioner,
        feature_normalizer,
        skipped,
    })
}
