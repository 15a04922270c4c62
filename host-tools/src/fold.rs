//! Folds the trainer's unfolded checkpoint into the blob's tensors, in f64 (weights/README.md,
//! "Folding"): what does not depend on the input is computed once here, not on every step.

use policy_core::blob::TensorId;
use policy_core::{AttentionScore, Projector};

use crate::error::ToolError;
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

/// Folds and checks. The checkpoint must match the config exactly (see `Checkpoint::check`).
pub fn fold(spec: &ModelSpec, ckpt: &Checkpoint) -> Result<Vec<Folded>, ToolError> {
    ckpt.check(spec)?;
    let c = &spec.config;
    let e = c.embed_dim;
    let g = |n: &str| ckpt.get(n);
    let mut out = Vec::new();
    let fc_w = g("projector.fc.weight")?;
    let fc_b = g("projector.fc.bias")?;
    match c.projector {
        Projector::CrossAttention { queries, heads } => {
            let q = g("projector.queries")?;
            let w_in = g("projector.attention.in_proj_weight")?;
            let b_in = g("projector.attention.in_proj_bias")?;
            let w_o = g("projector.attention.out_proj.weight")?;
            let b_o = g("projector.attention.out_proj.bias")?;
            let (w_q, w_k, w_v) = (
                &w_in.data[..e * e],
                &w_in.data[e * e..2 * e * e],
                &w_in.data[2 * e * e..],
            );
            let (b_q, b_v) = (&b_in.data[..e], &b_in.data[2 * e..]);
            let hd = e / heads;
            let scale = 1.0 / (hd as f64).sqrt();
            // u_{k,h} = W_k,h^T (W_q,h q_k + b_q,h) / sqrt(hd); the b_k term is constant over
            // tokens and cancels in the softmax.
            let mut scores = Vec::with_capacity(queries * heads * e);
            for k in 0..queries {
                let qp: Vec<f64> = matvec(w_q, e, q.row(k))
                    .iter()
                    .zip(b_q)
                    .map(|(a, b)| a + b)
                    .collect();
                for h in 0..heads {
                    let rows = h * hd..(h + 1) * hd;
                    let u = matvec_t(&w_k[rows.start * e..rows.end * e], e, &qp[rows]);
                    scores.extend(u.iter().map(|x| x * scale));
                }
            }
            out.push(tensor(TensorId::SCORE_VECTORS, queries * heads, e, scores));
            out.push(tensor(TensorId::VALUE_WEIGHT, e, e, w_v.to_vec()));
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
            let const_in: Vec<f64> = matvec(&w_o.data, e, b_v)
                .iter()
                .zip(&b_o.data)
                .map(|(a, b)| a + b)
                .collect();
            let tiled: Vec<f64> = (0..queries)
                .flat_map(|_| const_in.iter().copied())
                .collect();
            let b: Vec<f64> = matvec(&fc_w.data, kin, &tiled)
                .iter()
                .zip(&fc_b.data)
                .map(|(a, b)| a + b)
                .collect();
            out.push(tensor(TensorId::OUT_WEIGHT, v, kin, w));
            out.push(tensor(TensorId::OUT_BIAS, 1, v, b));
        }
        Projector::PureAttention { queries, score } => {
            let q = g("projector.queries")?;
            let mut scores = Vec::with_capacity(queries * e);
            match score {
                AttentionScore::Dot => {
                    let (w_q, b_q) = (
                        g("projector.query_proj.weight")?,
                        g("projector.query_proj.bias")?,
                    );
                    let w_k = g("projector.key_proj.weight")?;
                    let scale = 1.0 / (e as f64).sqrt();
                    for k in 0..queries {
                        let qp: Vec<f64> = matvec(&w_q.data, e, q.row(k))
                            .iter()
                            .zip(&b_q.data)
                            .map(|(a, b)| a + b)
                            .collect();
                        scores.extend(matvec_t(&w_k.data, e, &qp).iter().map(|x| x * scale));
                    }
                }
                AttentionScore::Cosine => {
                    let s = g("projector.logit_scale")?.data[0];
                    for k in 0..queries {
                        let row = q.row(k);
                        let norm = row.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-8);
                        scores.extend(row.iter().map(|x| s * x / norm));
                    }
                }
            }
            out.push(tensor(TensorId::SCORE_VECTORS, queries, e, scores));
            out.push(copy(TensorId::OUT_WEIGHT, fc_w));
            out.push(bias(TensorId::OUT_BIAS, fc_b));
        }
        Projector::LinearPatchwise { .. } => {
            out.push(copy(TensorId::REDUCE_WEIGHT, g("projector.reduce.weight")?));
            out.push(bias(TensorId::REDUCE_BIAS, g("projector.reduce.bias")?));
            out.push(copy(TensorId::OUT_WEIGHT, fc_w));
            out.push(bias(TensorId::OUT_BIAS, fc_b));
        }
        Projector::Pca { .. } => {
            let comps = g("projector.components")?;
            let mean = g("projector.mean")?;
            // C (F - mean) = C F - C mean: the centring is a bias.
            let offset: Vec<f64> = matvec(&comps.data, e, &mean.data)
                .iter()
                .map(|x| -x)
                .collect();
            out.push(copy(TensorId::REDUCE_WEIGHT, comps));
            out.push(tensor(TensorId::REDUCE_BIAS, 1, offset.len(), offset));
            out.push(copy(TensorId::OUT_WEIGHT, fc_w));
            out.push(bias(TensorId::OUT_BIAS, fc_b));
        }
        Projector::SelfAttention { .. } => {
            // The 1/sqrt(d) scale stays a run-time f32 multiply: folding it into the f16 query
            // weights would round them a second time.
            out.push(copy(
                TensorId::SAP_QUERY_WEIGHT,
                g("projector.query.weight")?,
            ));
            out.push(bias(TensorId::SAP_QUERY_BIAS, g("projector.query.bias")?));
            out.push(copy(TensorId::SAP_KEY_WEIGHT, g("projector.key.weight")?));
            out.push(bias(TensorId::SAP_KEY_BIAS, g("projector.key.bias")?));
            out.push(copy(
                TensorId::SAP_VALUE_WEIGHT,
                g("projector.value.weight")?,
            ));
            out.push(bias(TensorId::SAP_VALUE_BIAS, g("projector.value.bias")?));
            out.push(copy(TensorId::OUT_WEIGHT, fc_w));
            out.push(bias(TensorId::OUT_BIAS, fc_b));
        }
    }
    out.push(copy(TensorId::ODOM_WEIGHT, g("odom_encoder.0.weight")?));
    out.push(bias(TensorId::ODOM_BIAS, g("odom_encoder.0.bias")?));
    out.push(copy(
        TensorId::ACTION_EMBEDDING,
        g("action_embedding.weight")?,
    ));
    out.push(copy(TensorId::GOAL_WEIGHT, g("goal_encoder.0.weight")?));
    out.push(bias(TensorId::GOAL_BIAS, g("goal_encoder.0.bias")?));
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
    out.push(copy(TensorId::POLICY_WEIGHT, g("policy_head.weight")?));
    out.push(bias(TensorId::POLICY_BIAS, g("policy_head.bias")?));
    out.push(copy(TensorId::AUX_WEIGHT, g("aux_head.weight")?));
    out.push(bias(TensorId::AUX_BIAS, g("aux_head.bias")?));
    if c.has_value_head {
        out.push(copy(TensorId::VALUE_HEAD_WEIGHT, g("value_head.weight")?));
        out.push(bias(TensorId::VALUE_HEAD_BIAS, g("value_head.bias")?));
    }
    let actions: Vec<f64> = spec
        .actions
        .iter()
        .flat_map(|[v, w]| [*v as f64, *w as f64])
        .collect();
    out.push(tensor(TensorId::ACTIONS, spec.actions.len(), 2, actions));
    Ok(out)
}
