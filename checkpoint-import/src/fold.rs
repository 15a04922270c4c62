//! Folds the trainer's unfolded checkpoint into the blob's tensors, in f64 (weights/README.md,
//! "Folding"): what does not depend on the input is computed once here, not on every step.
//!
//! Each projector kind is one [`KindFold`]: the state-dict tensors it reads (which
//! `Checkpoint::check` asks for) and the blob tensors it folds them into. [`kind_fold`] is
//! the one place host-side folding looks at which kind a config has.

use policy_core::blob::TensorId;
use policy_core::{AttentionScore, Config, ConvStack, Projector};

use crate::error::ImportError;
use crate::model_config::ModelSpec;
use crate::trainer_checkpoint::{Array, Checkpoint};

/// A folded tensor in f64, before rounding to its blob dtype.
#[derive(Clone, Debug, PartialEq)]
pub struct Folded {
    pub id: TensorId,
    pub rows: usize,
    pub cols: usize,
    pub values: Vec<f64>,
}

/// A state-dict tensor's name and shape.
pub type CheckpointTensor = (String, Vec<usize>);

fn tensor(id: TensorId, rows: usize, cols: usize, values: Vec<f64>) -> Folded {
    Folded {
        id,
        rows,
        cols,
        values,
    }
}

fn copy(id: TensorId, a: &Array) -> Folded {
    tensor(id, a.rows(), a.cols(), a.data.clone())
}

fn bias(id: TensorId, a: &Array) -> Folded {
    tensor(id, 1, a.data.len(), a.data.clone())
}

fn named(name: &str, shape: &[usize]) -> CheckpointTensor {
    (name.to_string(), shape.to_vec())
}

/// `m[rows x cols] . x`.
fn matvec(m: &[f64], cols: usize, x: &[f64]) -> Vec<f64> {
    m.chunks_exact(cols)
        .map(|row| row.iter().zip(x).map(|(a, b)| a * b).sum())
        .collect()
}

/// `m^T . x` for `m` of `rows x cols` (x has `rows` values).
fn matvec_t(m: &[f64], cols: usize, x: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; cols];
    for (row, xi) in m.chunks_exact(cols).zip(x) {
        for (o, a) in out.iter_mut().zip(row) {
            *o += a * xi;
        }
    }
    out
}

/// `a + b`, elementwise.
fn plus(a: &[f64], b: &[f64]) -> Vec<f64> {
    a.iter().zip(b).map(|(a, b)| a + b).collect()
}

/// The blob's `weight` and `bias` from the state dict's `{layer}.weight` and `{layer}.bias`,
/// as they are.
fn linear(
    ckpt: &Checkpoint,
    layer: &str,
    weight: TensorId,
    bias_id: TensorId,
) -> Result<[Folded; 2], ImportError> {
    Ok([
        copy(weight, ckpt.get(&format!("{layer}.weight"))?),
        bias(bias_id, ckpt.get(&format!("{layer}.bias"))?),
    ])
}

/// How one projector kind comes out of the trainer's checkpoint.
pub trait KindFold {
    /// The projector's state-dict tensors (`projector.*`), besides the shared `projector.fc`.
    fn checkpoint_tensors(&self, c: &Config) -> Vec<CheckpointTensor>;
    /// The kind's own blob tensors, from its state-dict tensors.
    fn fold(&self, c: &Config, ckpt: &Checkpoint) -> Result<Vec<Folded>, ImportError>;
    /// `proj.out_*` from the shared `projector.fc`: as it is, unless the kind folds a linear
    /// tail of its own into it (CAP's output projection).
    fn fold_out(&self, _: &Config, ckpt: &Checkpoint) -> Result<[Folded; 2], ImportError> {
        linear(
            ckpt,
            "projector.fc",
            TensorId::OUT_WEIGHT,
            TensorId::OUT_BIAS,
        )
    }
}

/// The folding of `p`'s kind.
pub fn kind_fold(p: &Projector) -> Box<dyn KindFold> {
    match *p {
        Projector::CrossAttention { queries, heads } => Box::new(CrossAttention { queries, heads }),
        Projector::PureAttention { queries, score } => Box::new(PureAttention { queries, score }),
        Projector::LinearPatchwise { dim } => Box::new(LinearPatchwise { dim }),
        Projector::Pca { components } => Box::new(Pca { components }),
        Projector::SelfAttention { qk_dim, value_dim } => {
            Box::new(SelfAttention { qk_dim, value_dim })
        }
        Projector::Lidar { convs } => Box::new(Lidar { convs }),
    }
}

/// CAP: `nn.MultiheadAttention` over K learned queries.
struct CrossAttention {
    queries: usize,
    heads: usize,
}

impl KindFold for CrossAttention {
    fn checkpoint_tensors(&self, c: &Config) -> Vec<CheckpointTensor> {
        let e = c.embed_dim;
        vec![
            named("projector.queries", &[self.queries, e]),
            named("projector.attention.in_proj_weight", &[3 * e, e]),
            named("projector.attention.in_proj_bias", &[3 * e]),
            named("projector.attention.out_proj.weight", &[e, e]),
            named("projector.attention.out_proj.bias", &[e]),
        ]
    }

    fn fold(&self, c: &Config, ckpt: &Checkpoint) -> Result<Vec<Folded>, ImportError> {
        let (queries, heads, e) = (self.queries, self.heads, c.embed_dim);
        let q = ckpt.get("projector.queries")?;
        let w_in = ckpt.get("projector.attention.in_proj_weight")?;
        let b_in = ckpt.get("projector.attention.in_proj_bias")?;
        let (w_q, w_k, w_v) = (
            &w_in.data[..e * e],
            &w_in.data[e * e..2 * e * e],
            &w_in.data[2 * e * e..],
        );
        let b_q = &b_in.data[..e];
        let hd = e / heads;
        let scale = 1.0 / (hd as f64).sqrt();
        // u_{k,h} = W_k,h^T (W_q,h q_k + b_q,h) / sqrt(hd); the b_k term is constant over
        // tokens and cancels in the softmax.
        let mut scores = Vec::with_capacity(queries * heads * e);
        for k in 0..queries {
            let qp = plus(&matvec(w_q, e, q.row(k)), b_q);
            for h in 0..heads {
                let rows = h * hd..(h + 1) * hd;
                let u = matvec_t(&w_k[rows.start * e..rows.end * e], e, &qp[rows]);
                scores.extend(u.iter().map(|x| x * scale));
            }
        }
        Ok(vec![
            tensor(TensorId::SCORE_VECTORS, queries * heads, e, scores),
            tensor(TensorId::VALUE_WEIGHT, e, e, w_v.to_vec()),
        ])
    }

    /// The output projection `W_o` (and the value bias through it) is linear after the pooling:
    /// folded into `fc`.
    fn fold_out(&self, c: &Config, ckpt: &Checkpoint) -> Result<[Folded; 2], ImportError> {
        let (queries, e) = (self.queries, c.embed_dim);
        let fc_w = ckpt.get("projector.fc.weight")?;
        let fc_b = ckpt.get("projector.fc.bias")?;
        let b_in = ckpt.get("projector.attention.in_proj_bias")?;
        let w_o = ckpt.get("projector.attention.out_proj.weight")?;
        let b_o = ckpt.get("projector.attention.out_proj.bias")?;
        let b_v = &b_in.data[2 * e..];
        // out_weight block k = fc_k . W_o;  out_bias = b_fc + sum_k fc_k (W_o b_v + b_o).
        let v = c.visual_dim;
        let kin = queries * e;
        let mut w = vec![0.0; v * kin];
        for (row_out, fc_row) in w.chunks_exact_mut(kin).zip(fc_w.data.chunks_exact(kin)) {
            for k in 0..queries {
                let dst = &mut row_out[k * e..(k + 1) * e];
                for (i, &f) in fc_row[k * e..(k + 1) * e].iter().enumerate() {
                    for (d, o) in dst.iter_mut().zip(&w_o.data[i * e..(i + 1) * e]) {
                        *d += f * o;
                    }
                }
            }
        }
        let const_in = plus(&matvec(&w_o.data, e, b_v), &b_o.data);
        let tiled: Vec<f64> = (0..queries)
            .flat_map(|_| const_in.iter().copied())
            .collect();
        let b = plus(&matvec(&fc_w.data, kin, &tiled), &fc_b.data);
        Ok([
            tensor(TensorId::OUT_WEIGHT, v, kin, w),
            tensor(TensorId::OUT_BIAS, 1, v, b),
        ])
    }
}

/// PAP: K queries scored against the tokens, by a projected dot product or a cosine.
struct PureAttention {
    queries: usize,
    score: AttentionScore,
}

impl KindFold for PureAttention {
    fn checkpoint_tensors(&self, c: &Config) -> Vec<CheckpointTensor> {
        let e = c.embed_dim;
        let mut t = vec![named("projector.queries", &[self.queries, e])];
        match self.score {
            AttentionScore::Dot => t.extend([
                named("projector.query_proj.weight", &[e, e]),
                named("projector.query_proj.bias", &[e]),
                named("projector.key_proj.weight", &[e, e]),
                named("projector.key_proj.bias", &[e]),
            ]),
            AttentionScore::Cosine => t.push(named("projector.logit_scale", &[])),
        }
        t
    }

    fn fold(&self, c: &Config, ckpt: &Checkpoint) -> Result<Vec<Folded>, ImportError> {
        let (queries, e) = (self.queries, c.embed_dim);
        let q = ckpt.get("projector.queries")?;
        let mut scores = Vec::with_capacity(queries * e);
        match self.score {
            AttentionScore::Dot => {
                let w_q = ckpt.get("projector.query_proj.weight")?;
                let b_q = ckpt.get("projector.query_proj.bias")?;
                let w_k = ckpt.get("projector.key_proj.weight")?;
                let scale = 1.0 / (e as f64).sqrt();
                for k in 0..queries {
                    let qp = plus(&matvec(&w_q.data, e, q.row(k)), &b_q.data);
                    scores.extend(matvec_t(&w_k.data, e, &qp).iter().map(|x| x * scale));
                }
            }
            AttentionScore::Cosine => {
                let s = ckpt.get("projector.logit_scale")?.data[0];
                for k in 0..queries {
                    let row = q.row(k);
                    let norm = row.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-8);
                    scores.extend(row.iter().map(|x| s * x / norm));
                }
            }
        }
        Ok(vec![tensor(TensorId::SCORE_VECTORS, queries, e, scores)])
    }
}

/// LPR: the trainer's per-token linear map, as it is.
struct LinearPatchwise {
    dim: usize,
}

impl KindFold for LinearPatchwise {
    fn checkpoint_tensors(&self, c: &Config) -> Vec<CheckpointTensor> {
        vec![
            named("projector.reduce.weight", &[self.dim, c.embed_dim]),
            named("projector.reduce.bias", &[self.dim]),
        ]
    }

    fn fold(&self, _: &Config, ckpt: &Checkpoint) -> Result<Vec<Folded>, ImportError> {
        let reduce = linear(
            ckpt,
            "projector.reduce",
            TensorId::REDUCE_WEIGHT,
            TensorId::REDUCE_BIAS,
        )?;
        Ok(reduce.into())
    }
}

/// PCA: the components, with the centring folded into a bias.
struct Pca {
    components: usize,
}

impl KindFold for Pca {
    fn checkpoint_tensors(&self, c: &Config) -> Vec<CheckpointTensor> {
        vec![
            named("projector.mean", &[c.embed_dim]),
            named("projector.components", &[self.components, c.embed_dim]),
        ]
    }

    fn fold(&self, c: &Config, ckpt: &Checkpoint) -> Result<Vec<Folded>, ImportError> {
        let comps = ckpt.get("projector.components")?;
        let mean = ckpt.get("projector.mean")?;
        // C (F - mean) = C F - C mean: the centring is a bias.
        let offset: Vec<f64> = matvec(&comps.data, c.embed_dim, &mean.data)
            .iter()
            .map(|x| -x)
            .collect();
        Ok(vec![
            copy(TensorId::REDUCE_WEIGHT, comps),
            tensor(TensorId::REDUCE_BIAS, 1, offset.len(), offset),
        ])
    }
}

/// SAP: the three projections, as they are.
struct SelfAttention {
    qk_dim: usize,
    value_dim: usize,
}

impl KindFold for SelfAttention {
    fn checkpoint_tensors(&self, c: &Config) -> Vec<CheckpointTensor> {
        let (d, dv, e) = (self.qk_dim, self.value_dim, c.embed_dim);
        vec![
            named("projector.query.weight", &[d, e]),
            named("projector.query.bias", &[d]),
            named("projector.key.weight", &[d, e]),
            named("projector.key.bias", &[d]),
            named("projector.value.weight", &[dv, e]),
            named("projector.value.bias", &[dv]),
        ]
    }

    fn fold(&self, _: &Config, ckpt: &Checkpoint) -> Result<Vec<Folded>, ImportError> {
        // The 1/sqrt(d) scale stays a run-time f32 multiply: folding it into the f16 query
        // weights would round them a second time.
        let mut out = Vec::with_capacity(6);
        for (layer, weight, bias) in [
            (
                "projector.query",
                TensorId::SAP_QUERY_WEIGHT,
                TensorId::SAP_QUERY_BIAS,
            ),
            (
                "projector.key",
                TensorId::SAP_KEY_WEIGHT,
                TensorId::SAP_KEY_BIAS,
            ),
            (
                "projector.value",
                TensorId::SAP_VALUE_WEIGHT,
                TensorId::SAP_VALUE_BIAS,
            ),
        ] {
            out.extend(linear(ckpt, layer, weight, bias)?);
        }
        Ok(out)
    }
}

/// Lidar: the convolutions as they are, `(c_out, c_in, k)` read row-major as
/// `(c_out, c_in k)`; nothing of them is independent of the scan.
struct Lidar {
    convs: ConvStack,
}

impl KindFold for Lidar {
    fn checkpoint_tensors(&self, _: &Config) -> Vec<CheckpointTensor> {
        let mut c_in = 1;
        let mut out = Vec::new();
        for (i, conv) in self.convs.layers().iter().enumerate() {
            let c_out = conv.channels;
            out.push(named(
                &format!("projector.convs.{i}.weight"),
                &[c_out, c_in, conv.kernel],
            ));
            out.push(named(&format!("projector.convs.{i}.bias"), &[c_out]));
            c_in = c_out;
        }
        out
    }

    fn fold(&self, _: &Config, ckpt: &Checkpoint) -> Result<Vec<Folded>, ImportError> {
        let mut out = Vec::new();
        for i in 0..self.convs.layers().len() {
            out.extend(linear(
                ckpt,
                &format!("projector.convs.{i}"),
                TensorId::lidar_conv_weight(i),
                TensorId::lidar_conv_bias(i),
            )?);
        }
        Ok(out)
    }
}

/// Folds and checks. The checkpoint must match the config exactly (see `Checkpoint::check`).
pub fn fold(spec: &ModelSpec, ckpt: &Checkpoint) -> Result<Vec<Folded>, ImportError> {
    ckpt.check(spec)?;
    let c = &spec.config;
    let kind = kind_fold(&c.projector);
    let mut out = kind.fold(c, ckpt)?;
    out.extend(kind.fold_out(c, ckpt)?);
    fold_shared(spec, ckpt, &mut out)?;
    Ok(out)
}

/// The heads' layers in the state dict and their blob tensors, the value head last (a config
/// may have none).
const HEADS: [(&str, TensorId, TensorId); 3] = [
    (
        "policy_head",
        TensorId::POLICY_WEIGHT,
        TensorId::POLICY_BIAS,
    ),
    ("aux_head", TensorId::AUX_WEIGHT, TensorId::AUX_BIAS),
    (
        "value_head",
        TensorId::VALUE_HEAD_WEIGHT,
        TensorId::VALUE_HEAD_BIAS,
    ),
];

/// The encoders, the GRU, the heads and the action table: the same for every projector.
fn fold_shared(
    spec: &ModelSpec,
    ckpt: &Checkpoint,
    out: &mut Vec<Folded>,
) -> Result<(), ImportError> {
    let c = &spec.config;
    let g = |n: &str| ckpt.get(n);
    out.extend(linear(
        ckpt,
        "odom_encoder.0",
        TensorId::ODOM_WEIGHT,
        TensorId::ODOM_BIAS,
    )?);
    out.push(copy(
        TensorId::ACTION_EMBEDDING,
        g("action_embedding.weight")?,
    ));
    out.extend(linear(
        ckpt,
        "goal_encoder.0",
        TensorId::GOAL_WEIGHT,
        TensorId::GOAL_BIAS,
    )?);
    for l in 0..c.num_layers {
        out.push(copy(
            TensorId::gru_w_ih(l),
            g(&format!("memory.weight_ih_l{l}"))?,
        ));
        out.push(copy(
            TensorId::gru_w_hh(l),
            g(&format!("memory.weight_hh_l{l}"))?,
        ));
        out.push(bias(
            TensorId::gru_b_ih(l),
            g(&format!("memory.bias_ih_l{l}"))?,
        ));
        out.push(bias(
            TensorId::gru_b_hh(l),
            g(&format!("memory.bias_hh_l{l}"))?,
        ));
    }
    let heads = if c.has_value_head { 3 } else { 2 };
    for (layer, weight, bias) in HEADS.into_iter().take(heads) {
        out.extend(linear(ckpt, layer, weight, bias)?);
    }
    let actions: Vec<f64> = spec
        .actions
        .iter()
        .flat_map(|[v, w]| [*v as f64, *w as f64])
        .collect();
    out.push(tensor(TensorId::ACTIONS, spec.actions.len(), 2, actions));
    Ok(())
}
