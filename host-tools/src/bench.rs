//! `policy-tools bench`: the paper's configurations at full size (E=768, P=256, H=1024), one
//! thread. Per config: the median step time, and the median time to read the blob's bytes
//! once, measured in the same run, since reading the weights is the physical floor of a step.
//! With `--torch PYTHON`, also the PyTorch eager f32 step of the same config, and the ratio.

use std::hint::black_box;
use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

use clap::Args;
use policy_core::{
    AttentionScore, Config, Episode, Features, Model, Odometry, PolarGoal, Projector,
};
use serde_json::json;

use crate::commands::{aligned_words, blob_bytes, load_model};
use crate::error::ToolError;
use crate::synthetic::{random_blob, random_frame};

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Print one JSON object per line instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Timed steps per config.
    #[arg(long, default_value_t = 200)]
    pub steps: usize,
    /// Only configs whose name contains this.
    #[arg(long)]
    pub only: Option<String>,
    /// A Python with torch: also time PyTorch eager f32 on the same step.
    #[arg(long)]
    pub torch: Option<PathBuf>,
}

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

/// Times `steps` steps of `config` on a random blob.
pub fn measure(config: &Config, steps: usize) -> Result<Measured, ToolError> {
    let blob = random_blob(config, 7);
    let words = aligned_words(&blob);
    let model: Model<'_> = load_model(&words, std::path::Path::new("<bench>"))?;
    let req = model.requirements();
    let mut scratch = vec![0f32; req.scratch_f32];
    let mut hidden = vec![0f32; req.hidden_f32];
    let mut episode =
        Episode::new(config, &mut hidden).map_err(|e| ToolError::Step(e.to_string()))?;
    episode
        .start(PolarGoal { r: 50.0, phi: 0.5 })
        .map_err(|e| ToolError::Step(e.to_string()))?;
    let frame = random_frame(config, 11);
    let odom = Odometry {
        x: 0.1,
        y: 0.0,
        theta: 0.0,
        v: 0.4,
        w: 0.0,
    };
    let mut step_times = Vec::with_capacity(steps);
    let mut read_times = Vec::with_capacity(steps);
    for i in 0..steps + 5 {
        let t0 = Instant::now();
        let out = model
            .step(
                &mut scratch,
                &mut episode,
                Features::F32(black_box(&frame)),
                &odom,
            )
            .map_err(|e| ToolError::Step(e.to_string()))?;
        black_box(out);
        let t1 = Instant::now();
        black_box(read_once(black_box(blob_bytes(&words))));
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

fn torch_step_ms(
    python: &PathBuf,
    name: &str,
    config: &Config,
    steps: usize,
) -> Result<f64, ToolError> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/trainer_ref/bench_step.py");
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
    };
    for (flag, value) in params {
        kind_args.extend([flag.to_string(), value]);
    }
    let out = Command::new(python)
        .arg(script)
        .args(&kind_args)
        .args(["--steps", &steps.to_string(), "--threads", "1"])
        .output()
        .map_err(|e| ToolError::Usage(format!("running {}: {e}", python.display())))?;
    if !out.status.success() {
        return Err(ToolError::Usage(format!(
            "bench_step.py for {name} failed: {}",
            String::from_utf8_lossy(&out.stderr)
        )));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .unwrap_or("{}");
    let v: serde_json::Value = serde_json::from_str(line)
        .map_err(|e| ToolError::Usage(format!("bench_step.py output: {e}")))?;
    v["median_step_ms"]
        .as_f64()
        .ok_or_else(|| ToolError::Usage(format!("bench_step.py printed no median_step_ms: {line}")))
}

pub fn run(a: &BenchArgs) -> Result<(), ToolError> {
    if !a.json {
        println!("backend: {:?}", policy_core::backend());
        println!(
            "{:<8} {:>11} {:>11} {:>12} {:>10} {:>10} {:>11} {:>9}",
            "config",
            "step ms",
            "read ms",
            "step/read",
            "min s/r",
            "blob MB",
            "torch ms",
            "speedup"
        );
    }
    for (name, config) in paper_configs() {
        if a.only.as_deref().is_some_and(|o| !name.contains(o)) {
            continue;
        }
        let m = measure(&config, a.steps.max(1))?;
        let torch = match &a.torch {
            Some(py) => Some(torch_step_ms(py, name, &config, 50)?),
            None => None,
        };
        let ratio = m.step_ms / m.read_ms;
        if a.json {
            println!(
                "{}",
                json!({"config": name, "median_step_ms": m.step_ms, "read_weights_ms": m.read_ms,
                       "step_over_read": ratio, "blob_bytes": m.blob_bytes,
                       "min_step_ms": m.step_min_ms, "min_read_ms": m.read_min_ms,
                       "backend": format!("{:?}", policy_core::backend()),
                       "torch_eager_f32_ms": torch, "speedup_vs_torch": torch.map(|t| t / m.step_ms)})
            );
        } else {
            let t = torch.map_or("-".to_string(), |t| format!("{t:.3}"));
            let s = torch.map_or("-".to_string(), |t| format!("{:.1}x", t / m.step_ms));
            println!(
                "{name:<8} {:>11.3} {:>11.3} {:>12.2} {:>10.2} {:>10.1} {:>11} {:>9}",
                m.step_ms,
                m.read_ms,
                ratio,
                m.step_min_ms / m.read_min_ms,
                m.blob_bytes as f64 / 1e6,
                t,
                s
            );
        }
    }
    Ok(())
}
