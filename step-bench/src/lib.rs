//! Step timing for `policy-tools bench` and `benches/step.rs`: the paper's configurations at
//! full size (E=768, P=256, H=1024), on one thread or split over two (policy-core's
//! `Model::hidden_products` on a second thread while the first projects the frame). Per config: the median step time, and the
//! median time to read the blob's bytes once, measured in the same run, since reading the
//! weights is the physical floor of a step; and, through `trainer/bench_step.py`, the
//! PyTorch eager f32 step of the same config.

mod error;

use std::hint::black_box;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

use policy_core::blob::{expected_tensors, Dtype, TensorData, TensorId};
use policy_core::{
    AlignedBuf, AttentionScore, Config, Episode, Features, Model, Odometry, PolarGoal, Projector,
    StepError, StepOutput,
};
use seeded::{random_blob, random_frame, Init, PAPER_ACTIONS};

use blob_files::load_model;
use quantize::Plan;
pub use quantize::Precision;

pub use error::BenchError;

/// The paper's configurations.
pub fn paper_configs() -> Vec<(&'static str, Config)> {
    let p = Config::paper;
    vec![
        (
            "cap_k4",
            p(Projector::CrossAttention {
                queries: 4,
                heads: 4,
            }),
        ),
        (
            "pap_k1",
            p(Projector::PureAttention {
                queries: 1,
                score: AttentionScore::Dot,
            }),
        ),
        (
            "pap_k4",
            p(Projector::PureAttention {
                queries: 4,
                score: AttentionScore::Dot,
            }),
        ),
        (
            "pap_k8",
            p(Projector::PureAttention {
                queries: 8,
                score: AttentionScore::Dot,
            }),
        ),
        ("lpr_d4", p(Projector::LinearPatchwise { dim: 4 })),
        ("lpr_d8", p(Projector::LinearPatchwise { dim: 8 })),
        ("pca_c4", p(Projector::Pca { components: 4 })),
        (
            "sap",
            p(Projector::SelfAttention {
                qk_dim: 64,
                value_dim: 4,
            }),
        ),
    ]
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Reads every byte once, as fast as one core can (the physical floor of a step).
fn read_once(bytes: &[u8]) -> u64 {
    // Several far-apart streams with wide loads: the fastest plain read this core manages.
    policy_core::bench_support::read_floor(bytes)
}

pub struct Measured {
    pub step_ms: f64,
    pub read_ms: f64,
    /// The fastest of the timed runs: less sensitive than the median to a loaded machine.
    pub step_min_ms: f64,
    pub read_min_ms: f64,
    pub blob_bytes: usize,
}

/// Times `steps` steps of `config` on a random blob (every matrix f16).
pub fn measure(config: &Config, steps: usize) -> Result<Measured, BenchError> {
    measure_blob(config, random_blob(config, 7, &Init::FAN_IN), steps, 1)
}

/// Times `steps` steps of `config` on a random blob at `precision`'s plan.
pub fn measure_at(
    config: &Config,
    precision: Precision,
    steps: usize,
) -> Result<Measured, BenchError> {
    measure_on_threads(config, precision, steps, 1)
}

/// Times `steps` steps of `config` at `precision` on `threads` threads (1, or 2: the step
/// split over two cores, a scoped thread spawned per step as a host caller would).
pub fn measure_on_threads(
    config: &Config,
    precision: Precision,
    steps: usize,
    threads: usize,
) -> Result<Measured, BenchError> {
    measure_blob(
        config,
        random_blob_at(config, precision, 7)?,
        steps,
        threads,
    )
}

/// A random blob of `config` at `precision`'s plan (what `bench` and `hil --paper` run).
pub fn random_blob_at(
    config: &Config,
    precision: Precision,
    seed: u64,
) -> Result<Vec<u8>, BenchError> {
    Ok(match precision {
        Precision::F16 => random_blob(config, seed, &Init::FAN_IN),
        Precision::Int8 => random_int8_blob(config, seed)?,
        Precision::Int8q => random_plan_blob(config, &Plan::default_int8q(config), seed)?,
        // No trace to measure a random blob on: the safe plan, as auto without a trace.
        Precision::Auto => random_plan_blob(config, &Plan::safe(config), seed)?,
    })
}

/// A random blob at the default int8 plan: int8 values uniform over the whole range with a
/// trainer-like per-row scale (rows of +-1/sqrt(fan-in)), the other tensors as in
/// `random_blob`.
fn random_int8_blob(config: &Config, seed: u64) -> Result<Vec<u8>, BenchError> {
    random_plan_blob(config, &Plan::default_int8(config), seed)
}

/// A random blob at `plan`, int8 tensors as in `random_int8_blob`.
fn random_plan_blob(config: &Config, plan: &Plan, seed: u64) -> Result<Vec<u8>, BenchError> {
    let mut rng = seeded::Rng::new(seed);
    let tensors = expected_tensors(config)
        .as_slice()
        .iter()
        .map(|s| {
            let (rows, cols, n) = (s.rows, s.cols, s.rows * s.cols);
            let bound = 1.0 / (cols.max(1) as f32).sqrt();
            let dtype = plan
                .dtypes
                .iter()
                .find(|(id, _)| *id == s.id)
                .map_or(s.dtype, |(_, d)| *d);
            let data = match (s.id, dtype) {
                (TensorId::ACTIONS, _) => TensorData::F32 {
                    rows,
                    cols,
                    values: (0..rows).flat_map(|a| PAPER_ACTIONS[a % 28]).collect(),
                },
                (_, Dtype::I8) => TensorData::I8 {
                    rows,
                    cols,
                    values: (0..n)
                        .map(|_| (rng.below(255) as i32 - 127) as i8)
                        .collect(),
                    scales: vec![bound / 127.0; rows],
                },
                (_, Dtype::I8Q) => TensorData::I8Q {
                    rows,
                    cols,
                    values: (0..n)
                        .map(|_| (rng.below(255) as i32 - 127) as i8)
                        .collect(),
                    scales: vec![bound / 127.0; rows],
                },
                (_, Dtype::F16) => TensorData::F16 {
                    rows,
                    cols,
                    values: (0..n)
                        .map(|_| half::f16::from_f32(rng.symmetric(bound)))
                        .collect(),
                },
                (_, Dtype::F32) => TensorData::F32 {
                    rows,
                    cols,
                    values: (0..n).map(|_| rng.symmetric(bound)).collect(),
                },
            };
            (s.id, data)
        })
        .collect::<Vec<_>>();
    Ok(policy_core::blob::write(config, &tensors)?)
}

/// Where a timed episode drives to: 50 m out, so that no timed step resets.
pub const BENCH_GOAL: PolarGoal = PolarGoal { r: 50.0, phi: 0.5 };

/// The odometry every timed step reads.
pub const BENCH_ODOMETRY: Odometry = Odometry {
    x: 0.1,
    y: 0.0,
    theta: 0.0,
    v: 0.4,
    w: 0.0,
};

/// The buffers of a model's steps on `threads` threads: one (`Model::step`), or two
/// ([`step_two_threads`]).
pub struct Stepper {
    threads: usize,
    scratch: Vec<f32>,
    products: Vec<f32>,
}

impl Stepper {
    pub fn new(model: &Model<'_>, threads: usize) -> Self {
        let req = model.requirements();
        Stepper {
            threads,
            scratch: vec![0f32; req.scratch_f32],
            products: vec![0f32; req.products_f32],
        }
    }

    /// One step of `model` (the model these buffers were sized for).
    pub fn step(
        &mut self,
        model: &Model<'_>,
        episode: &mut Episode<'_>,
        features: Features<'_>,
        odom: &Odometry,
    ) -> Result<StepOutput, StepError> {
        let scratch = &mut self.scratch;
        if self.threads == 2 {
            step_two_threads(model, scratch, &mut self.products, episode, features, odom)
        } else {
            model.step(scratch, episode, features, odom)
        }
    }
}

/// One step split over two threads: the hidden-to-hidden products on a scoped thread while
/// this one projects the frame; bit-identical to `Model::step`.
pub fn step_two_threads(
    model: &Model<'_>,
    scratch: &mut [f32],
    products: &mut [f32],
    episode: &mut Episode<'_>,
    features: Features<'_>,
    odom: &Odometry,
) -> Result<StepOutput, StepError> {
    let shared = &*episode;
    let (hh, projected) = std::thread::scope(|s| {
        let second = s.spawn(|| model.hidden_products(shared, odom, products));
        let projected = model.project(scratch, features);
        // policy-core never panics; a panic there is a bug worth seeing whole.
        let hh = second
            .join()
            .unwrap_or_else(|e| std::panic::resume_unwind(e));
        (hh, projected)
    });
    projected?.step_with(episode, odom, &hh?)
}

/// Times `steps` steps of `config` on `blob`, on `threads` threads (1 or 2).
fn measure_blob(
    config: &Config,
    blob: Vec<u8>,
    steps: usize,
    threads: usize,
) -> Result<Measured, BenchError> {
    let aligned = AlignedBuf::from_bytes(&blob);
    let model: Model<'_> = load_model(&aligned, std::path::Path::new("<bench>"))?;
    let mut stepper = Stepper::new(&model, threads);
    let mut hidden = vec![0f32; model.requirements().hidden_f32];
    let mut episode = Episode::new(config, &mut hidden)?;
    episode.start(BENCH_GOAL)?;
    let frame = random_frame(config, 11);
    let odom = BENCH_ODOMETRY;
    let mut step_times = Vec::with_capacity(steps);
    let mut read_times = Vec::with_capacity(steps);
    for i in 0..steps + 5 {
        let t0 = Instant::now();
        let features = Features::F32(black_box(&frame));
        let out = stepper.step(&model, &mut episode, features, &odom)?;
        black_box(out);
        let t1 = Instant::now();
        black_box(read_once(black_box(aligned.as_bytes())));
        let t2 = Instant::now();
        if i >= 5 {
            step_times.push((t1 - t0).as_secs_f64() * 1e3);
            read_times.push((t2 - t1).as_secs_f64() * 1e3);
        }
    }
    let min = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
    Ok(Measured {
        step_min_ms: min(&step_times),
        read_min_ms: min(&read_times),
        step_ms: median(step_times),
        read_ms: median(read_times),
        blob_bytes: blob.len(),
    })
}

/// Median step time of PyTorch eager f32 on the same config, from `trainer/bench_step.py`
/// run by `python` (which must have torch).
/// Fails with [`BenchError::TorchMissing`] when `python` cannot import torch, before any timing.
pub fn check_torch(python: &Path) -> Result<(), BenchError> {
    let out = Command::new(python)
        .args(["-c", "import torch"])
        .output()
        .map_err(|source| BenchError::TorchSpawn {
            python: python.to_path_buf(),
            source,
        })?;
    if out.status.success() {
        Ok(())
    } else {
        Err(BenchError::TorchMissing {
            python: python.to_path_buf(),
        })
    }
}

pub fn torch_step_ms(
    python: &Path,
    name: &str,
    config: &Config,
    steps: usize,
) -> Result<f64, BenchError> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../trainer/bench_step.py");
    let mut kind_args: Vec<String> = vec!["--kind".into(), config.projector.name().into()];
    let params: Vec<(&str, String)> = match config.projector {
        Projector::CrossAttention { queries, heads } => vec![
            ("--queries", queries.to_string()),
            ("--heads", heads.to_string()),
        ],
        Projector::PureAttention { queries, score } => vec![
            ("--queries", queries.to_string()),
            (
                "--score",
                match score {
                    AttentionScore::Dot => "dot".into(),
                    AttentionScore::Cosine => "cosine".into(),
                },
            ),
        ],
        Projector::LinearPatchwise { dim } => vec![("--dim", dim.to_string())],
        Projector::Pca { components } => vec![("--components", components.to_string())],
        Projector::SelfAttention { qk_dim, value_dim } => vec![
            ("--qk-dim", qk_dim.to_string()),
            ("--value-dim", value_dim.to_string()),
        ],
        Projector::Lidar { convs } => {
            let list = |f: fn(&policy_core::Conv1d) -> usize| {
                let v: Vec<String> = convs.layers().iter().map(|l| f(l).to_string()).collect();
                v.join(",")
            };
            vec![
                ("--channels", list(|l| l.channels)),
                ("--kernels", list(|l| l.kernel)),
                ("--strides", list(|l| l.stride)),
                ("--tokens", config.tokens.to_string()),
            ]
        }
    };
    for (flag, value) in params {
        kind_args.extend([flag.to_string(), value]);
    }
    let out = Command::new(python)
        .arg(script)
        .args(&kind_args)
        .args(["--steps", &steps.to_string(), "--threads", "1"])
        .output()
        .map_err(|source| BenchError::TorchSpawn {
            python: python.to_path_buf(),
            source,
        })?;
    if !out.status.success() {
        return Err(BenchError::TorchFailed {
            config: name.into(),
            stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
        });
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .unwrap_or("{}");
    let v: serde_json::Value = serde_json::from_str(line).map_err(BenchError::TorchOutput)?;
    v["median_step_ms"]
        .as_f64()
        .ok_or_else(|| BenchError::TorchNoMedian { line: line.into() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_thread_steps_equal_one_thread_steps() {
        let config = Config {
            tokens: 8,
            embed_dim: 16,
            visual_dim: 20,
            hidden_size: 32,
            ..Config::paper(Projector::CrossAttention {
                queries: 2,
                heads: 4,
            })
        };
        let blob = AlignedBuf::from_bytes(&random_blob(&config, 3, &Init::FAN_IN));
        let model = Model::from_bytes(blob.as_bytes()).unwrap();
        let frame = random_frame(&config, 4);
        let run = |threads: usize| {
            let mut stepper = Stepper::new(&model, threads);
            let mut hidden = vec![0f32; model.requirements().hidden_f32];
            let mut episode = Episode::new(&config, &mut hidden).unwrap();
            episode.start(PolarGoal { r: 3.0, phi: 0.2 }).unwrap();
            let mut outputs = Vec::new();
            for t in 0..6 {
                let odom = Odometry {
                    x: 0.3 * t as f32,
                    ..Odometry::default()
                };
                let out = stepper.step(&model, &mut episode, Features::F32(&frame), &odom);
                outputs.push(out.unwrap());
            }
            (outputs, episode.hidden().to_vec())
        };
        let one = run(1);
        assert!(one.0.iter().any(|o| o.reset));
        assert_eq!(run(2), one);
    }
}
