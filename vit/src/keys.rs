//! Reading a state dict by name: taking the keys a layout needs (remembering the missing ones),
//! skipping the ones known not to feed the features, and reshaping what published
//! checkpoints store into the encoder's shapes.

use candle_core::Tensor;

use crate::config::{Family, VitConfig};
use crate::error::{Context, Result, VitError};
use crate::layout::Layout;
use crate::names::{BlockNames, Qkv};
use crate::params::BlockParams;
use crate::pos_embed::PosGrid;
use crate::weights_file::TensorMap;

/// Consumes keys; remembers what was asked for and not found.
pub(super) struct Keys {
    map: TensorMap,
    missing: Vec<String>,
    skipped: Vec<String>,
}

impl Keys {
    pub(super) fn new(map: TensorMap) -> Self {
        Keys {
            map,
            missing: Vec::new(),
            skipped: Vec::new(),
        }
    }
    pub(super) fn contains(&self, name: &str) -> bool {
        self.map.contains_key(name)
    }
    pub(super) fn take(&mut self, name: &str) -> Option<Tensor> {
        self.map.remove(name)
    }
    pub(super) fn need(&mut self, name: &str) -> Option<Tensor> {
        let t = self.map.remove(name);
        if t.is_none() {
            self.missing.push(name.to_string());
        }
        t
    }
    pub(super) fn pair(&mut self, prefix: &str) -> Option<(Tensor, Tensor)> {
        let w = self.need(&format!("{prefix}.weight"));
        let b = self.need(&format!("{prefix}.bias"));
        Some((w?, b?))
    }
    pub(super) fn skip_where(&mut self, pred: impl Fn(&str) -> bool) {
        let names: Vec<String> = self.map.keys().filter(|k| pred(k)).cloned().collect();
        for n in names {
            self.map.remove(&n);
            self.skipped.push(n);
        }
    }
    pub(super) fn finish(self, layout: Layout) -> Result<Vec<String>> {
        if !self.map.is_empty() {
            return Err(VitError::UnknownKeys {
                layout: layout.to_string(),
                keys: self.map.into_keys().collect(),
            });
        }
        if !self.missing.is_empty() {
            return Err(VitError::MissingKeys {
                layout: layout.to_string(),
                keys: self.missing,
            });
        }
        Ok(self.skipped)
    }
}

/// The `depth` blocks under `prefix`; `None` when one is incomplete (the missing keys are
/// remembered in `keys`).
pub(super) fn take_blocks(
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
pub(super) fn tokens2d(name: &str, t: Tensor, e: usize) -> Result<Tensor> {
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

/// A patch embedding `(E, 3, p, p)` (conv) or `(E, 3 p p)` (linear) as `(E, 3 p p)`.
pub(super) fn flatten_patch(name: &str, t: Tensor, cfg: &VitConfig) -> Result<Tensor> {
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
pub(super) fn split_pos(name: &str, t: Tensor, e: usize) -> Result<(Option<Tensor>, PosGrid)> {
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

/// Three values (one per colour channel).
pub(super) fn rgb(name: &str, t: Tensor) -> Result<[f32; 3]> {
    let v = t.flatten_all().and_then(|t| t.to_vec1::<f32>()).ctx(name)?;
    <[f32; 3]>::try_from(v.as_slice()).map_err(|_| VitError::Shape {
        name: name.into(),
        expected: "3 values".into(),
        got: t.dims().to_vec(),
    })
}

/// Wrapper prefixes a training framework puts before the encoder's own names, tried in order.
const WRAPPER_PREFIXES: &[&str] = &[
    "module.encoder.",
    "module.",
    "encoder.",
    "backbone.",
    "model.",
    "dinov2.",
    "",
];

/// The map with the first wrapper prefix under which one of the `probe` keys exists removed
/// from every key that has it.
pub(super) fn strip_wrapper(map: TensorMap, probe: &[&str]) -> TensorMap {
    let prefix = WRAPPER_PREFIXES
        .iter()
        .find(|p| probe.iter().any(|k| map.contains_key(&format!("{p}{k}"))))
        .copied()
        .unwrap_or("");
    map.into_iter()
        .map(|(k, v)| match k.strip_prefix(prefix) {
            Some(s) => (s.to_string(), v),
            None => (k, v),
        })
        .collect()
}
