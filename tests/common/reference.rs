//! A plain f64 reference of the agent, written from the contract (weights/README.md) in its
//! unfolded form: the trainer's MHA, projections, `nn.GRU` and heads, and the episode rules.
//! It shares no code with policy-core or the folding in host-tools.

use std::collections::BTreeMap;

use checkpoint_import::model_config::ModelSpec;
use checkpoint_import::trainer_checkpoint::{Array, Checkpoint};
use policy_core::{Activation, AttentionScore, Projector};

pub struct Reference<'a> {
    pub spec: &'a ModelSpec,
    pub w: &'a BTreeMap<String, Array>,
}

fn matvec(a: &Array, x: &[f64]) -> Vec<f64> {
    (0..a.rows())
        .map(|r| a.row(r).iter().zip(x).map(|(p, q)| p * q).sum())
        .collect()
}

fn linear(w: &Array, b: &Array, x: &[f64]) -> Vec<f64> {
    matvec(w, x)
        .iter()
        .zip(&b.data)
        .map(|(p, q)| p + q)
        .collect()
}

fn softmax(v: &[f64]) -> Vec<f64> {
    let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let e: Vec<f64> = v.iter().map(|x| (x - m).exp()).collect();
    let s: f64 = e.iter().sum();
    e.iter().map(|x| x / s).collect()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(p, q)| p * q).sum()
}

fn act(kind: Activation, v: Vec<f64>) -> Vec<f64> {
    v.into_iter()
        .map(|x| match kind {
            Activation::Relu => x.max(0.0),
            Activation::Tanh => x.tanh(),
            Activation::Gelu => 0.5 * x * (1.0 + libm::erf(x / std::f64::consts::SQRT_2)),
            Activation::Identity => x,
        })
        .collect()
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

pub struct StepResult {
    pub logits: Vec<f64>,
    pub aux: Vec<f64>,
    pub value: Option<f64>,
    pub hidden: Vec<Vec<f64>>,
}

impl<'a> Reference<'a> {
    pub fn new(spec: &'a ModelSpec, ckpt: &'a Checkpoint) -> Self {
        Reference {
            spec,
            w: &ckpt.tensors,
        }
    }

    fn t(&self, name: &str) -> &Array {
        &self.w[name]
    }

    /// The projector's output before its final linear layer, in the runtime's bottleneck
    /// convention (CAP: the MHA value path without its bias `b_v`, which folds away).
    pub fn bottleneck(&self, frame: &[Vec<f64>]) -> Vec<f64> {
        let c = &self.spec.config;
        let e = c.embed_dim;
        match c.projector {
            Projector::CrossAttention { queries, heads } => {
                let w_in = self.t("projector.attention.in_proj_weight");
                let b_in = self.t("projector.attention.in_proj_bias");
                let hd = e / heads;
                let q_rows = Array::new(vec![e, e], w_in.data[..e * e].to_vec());
                let k_rows = Array::new(vec![e, e], w_in.data[e * e..2 * e * e].to_vec());
                let v_rows = Array::new(vec![e, e], w_in.data[2 * e * e..].to_vec());
                let keys: Vec<Vec<f64>> = frame
                    .iter()
                    .map(|f| {
                        matvec(&k_rows, f)
                            .iter()
                            .zip(&b_in.data[e..2 * e])
                            .map(|(a, b)| a + b)
                            .collect()
                    })
                    .collect();
                let values: Vec<Vec<f64>> = frame.iter().map(|f| matvec(&v_rows, f)).collect();
                let qs = self.t("projector.queries");
                let mut out = Vec::new();
                for k in 0..queries {
                    let q: Vec<f64> = matvec(&q_rows, qs.row(k))
                        .iter()
                        .zip(&b_in.data[..e])
                        .map(|(a, b)| a + b)
                        .collect();
                    let mut o = vec![0.0; e];
                    for h in 0..heads {
                        let r = h * hd..(h + 1) * hd;
                        let scores: Vec<f64> = keys
                            .iter()
                            .map(|kp| dot(&q[r.clone()], &kp[r.clone()]) / (hd as f64).sqrt())
                            .collect();
                        let a = softmax(&scores);
                        for (ap, vp) in a.iter().zip(&values) {
                            for i in r.clone() {
                                o[i] += ap * vp[i];
                            }
                        }
                    }
                    out.extend(o);
                }
                out
            }
            Projector::PureAttention { queries, score } => {
                let qs = self.t("projector.queries");
                let mut out = Vec::new();
                for k in 0..queries {
                    let scores: Vec<f64> = match score {
                        AttentionScore::Dot => {
                            let q = linear(
                                self.t("projector.query_proj.weight"),
                                self.t("projector.query_proj.bias"),
                                qs.row(k),
                            );
                            frame
                                .iter()
                                .map(|f| {
                                    let kp = linear(
                                        self.t("projector.key_proj.weight"),
                                        self.t("projector.key_proj.bias"),
                                        f,
                                    );
                                    dot(&q, &kp) / (e as f64).sqrt()
                                })
                                .collect()
                        }
                        AttentionScore::Cosine => {
                            let s = self.t("projector.logit_scale").data[0];
                            let q = qs.row(k);
                            let qn = dot(q, q).sqrt().max(1e-8);
                            frame
                                .iter()
                                .map(|f| s * dot(q, f) / (qn * dot(f, f).sqrt().max(1e-8)))
                                .collect()
                        }
                    };
                    out.extend(softmax(&scores));
                }
                out
            }
            Projector::LinearPatchwise { .. } => frame
                .iter()
                .flat_map(|f| {
                    linear(
                        self.t("projector.reduce.weight"),
                        self.t("projector.reduce.bias"),
                        f,
                    )
                })
                .collect(),
            Projector::Pca { .. } => {
                let mean = &self.t("projector.mean").data;
                frame
                    .iter()
                    .flat_map(|f| {
                        let centred: Vec<f64> = f.iter().zip(mean).map(|(a, b)| a - b).collect();
                        matvec(self.t("projector.components"), &centred)
                    })
                    .collect()
            }
            Projector::SelfAttention { qk_dim, .. } => {
                let proj = |n: &str, f: &[f64]| {
                    linear(
                        self.t(&format!("projector.{n}.weight")),
                        self.t(&format!("projector.{n}.bias")),
                        f,
                    )
                };
                let q: Vec<Vec<f64>> = frame.iter().map(|f| proj("query", f)).collect();
                let k: Vec<Vec<f64>> = frame.iter().map(|f| proj("key", f)).collect();
                let v: Vec<Vec<f64>> = frame.iter().map(|f| proj("value", f)).collect();
                let mut out = Vec::new();
                for qi in &q {
                    let a = softmax(
                        &k.iter()
                            .map(|kj| dot(qi, kj) / (qk_dim as f64).sqrt())
                            .collect::<Vec<_>>(),
                    );
                    let mut o = vec![0.0; v[0].len()];
                    for (aj, vj) in a.iter().zip(&v) {
                        for (oi, x) in o.iter_mut().zip(vj) {
                            *oi += aj * x;
                        }
                    }
                    out.extend(o);
                }
                out
            }
            Projector::Lidar { convs } => {
                // nn.Conv1d with padding_mode="circular", straight from its definition:
                // y[o, l] = b[o] + sum_{i, j} w[o, i, j] x[i, (l s + j - k/2) mod L].
                let mut x: Vec<Vec<f64>> = vec![frame.iter().map(|f| f[0]).collect()];
                for (n, conv) in convs.layers().iter().enumerate() {
                    let w = self.t(&format!("projector.convs.{n}.weight"));
                    let b = self.t(&format!("projector.convs.{n}.bias"));
                    let (k, s, len) = (conv.kernel as i64, conv.stride as i64, x[0].len() as i64);
                    let out_len = (len + 2 * (k / 2) - k) / s + 1;
                    let c_in = x.len();
                    let y: Vec<Vec<f64>> = (0..conv.channels)
                        .map(|o| {
                            let pre: Vec<f64> = (0..out_len)
                                .map(|l| {
                                    let mut acc = b.data[o];
                                    for (i, xi) in x.iter().enumerate() {
                                        for j in 0..k {
                                            let pos = (l * s + j - k / 2).rem_euclid(len);
                                            let wi = (o * c_in + i) * k as usize + j as usize;
                                            acc += w.data[wi] * xi[pos as usize];
                                        }
                                    }
                                    acc
                                })
                                .collect();
                            act(c.activation, pre)
                        })
                        .collect();
                    x = y;
                }
                x.concat() // channel-major, as x.flatten(1)
            }
        }
    }

    /// The projector's output f_t (visual, `visual_dim`).
    pub fn visual(&self, frame: &[Vec<f64>]) -> Vec<f64> {
        let mut b = self.bottleneck(frame);
        if let Projector::CrossAttention { queries, .. } = self.spec.config.projector {
            // Undo the bottleneck convention: the MHA output is W_o (values + b_v) + b_o.
            let e = self.spec.config.embed_dim;
            let b_v = &self.t("projector.attention.in_proj_bias").data[2 * e..];
            let mut full = Vec::new();
            for k in 0..queries {
                let head: Vec<f64> = b[k * e..(k + 1) * e]
                    .iter()
                    .zip(b_v)
                    .map(|(x, y)| x + y)
                    .collect();
                full.extend(linear(
                    self.t("projector.attention.out_proj.weight"),
                    self.t("projector.attention.out_proj.bias"),
                    &head,
                ));
            }
            b = full;
        }
        linear(
            self.t("projector.fc.weight"),
            self.t("projector.fc.bias"),
            &b,
        )
    }

    /// One step of encoders, GRU and heads.
    pub fn step(
        &self,
        frame: &[Vec<f64>],
        odom: &[f64; 5],
        prev: usize,
        goal: &[f64; 3],
        hidden: &[Vec<f64>],
    ) -> StepResult {
        let c = &self.spec.config;
        let mut x = self.visual(frame);
        x.extend(act(
            c.activation,
            linear(
                self.t("odom_encoder.0.weight"),
                self.t("odom_encoder.0.bias"),
                odom,
            ),
        ));
        x.extend(self.t("action_embedding.weight").row(prev).iter().copied());
        x.extend(act(
            c.activation,
            linear(
                self.t("goal_encoder.0.weight"),
                self.t("goal_encoder.0.bias"),
                goal,
            ),
        ));
        let h = c.hidden_size;
        let mut new_hidden = Vec::new();
        for (l, h_prev) in hidden.iter().enumerate().take(c.num_layers) {
            let gi = linear(
                self.t(&format!("memory.weight_ih_l{l}")),
                self.t(&format!("memory.bias_ih_l{l}")),
                &x,
            );
            let gh = linear(
                self.t(&format!("memory.weight_hh_l{l}")),
                self.t(&format!("memory.bias_hh_l{l}")),
                h_prev,
            );
            let hn: Vec<f64> = (0..h)
                .map(|j| {
                    let r = sigmoid(gi[j] + gh[j]);
                    let z = sigmoid(gi[h + j] + gh[h + j]);
                    let n = (gi[2 * h + j] + r * gh[2 * h + j]).tanh();
                    (1.0 - z) * n + z * h_prev[j]
                })
                .collect();
            x = hn.clone();
            new_hidden.push(hn);
        }
        let top = &new_hidden[c.num_layers - 1];
        StepResult {
            logits: linear(
                self.t("policy_head.weight"),
                self.t("policy_head.bias"),
                top,
            ),
            aux: linear(self.t("aux_head.weight"), self.t("aux_head.bias"), top),
            value: c
                .has_value_head
                .then(|| linear(self.t("value_head.weight"), self.t("value_head.bias"), top)[0]),
            hidden: new_hidden,
        }
    }
}

/// The episode rules of weights/README.md section 3, in f64.
pub struct ReferenceEpisode {
    pub goal_point: (f64, f64),
    pub goal_input: [f64; 3],
    pub origin: (f64, f64, f64),
    pub reset_done: bool,
    pub radius: f64,
}

impl ReferenceEpisode {
    pub fn start(r: f64, phi: f64, radius: f64) -> Self {
        let goal_point = (r * phi.cos(), r * phi.sin());
        ReferenceEpisode {
            goal_point,
            goal_input: [r, phi.cos(), phi.sin()],
            origin: (0.0, 0.0, 0.0),
            // The reset rule's distance, from the start pose (the origin).
            reset_done: goal_point.0.hypot(goal_point.1) < radius,
            radius,
        }
    }

    /// Returns (reset fired, odometry input).
    pub fn advance(&mut self, x: f64, y: f64, theta: f64, v: f64, w: f64) -> (bool, [f64; 5]) {
        let (dx, dy) = (self.goal_point.0 - x, self.goal_point.1 - y);
        let reset = !self.reset_done && (dx * dx + dy * dy).sqrt() < self.radius;
        if reset {
            let (s, c) = theta.sin_cos();
            let (rx, ry) = (c * dx + s * dy, -s * dx + c * dy);
            let rho = (rx * rx + ry * ry).sqrt();
            self.goal_input = if rho > 0.0 {
                [rho, rx / rho, ry / rho]
            } else {
                [0.0, 1.0, 0.0]
            };
            self.origin = (x, y, theta);
            self.reset_done = true;
        }
        let (x0, y0, t0) = self.origin;
        let (s, c) = t0.sin_cos();
        let (ox, oy) = (x - x0, y - y0);
        let dt = theta - t0;
        (
            reset,
            [
                c * ox + s * oy,
                -s * ox + c * oy,
                dt.sin().atan2(dt.cos()),
                v,
                w,
            ],
        )
    }
}
