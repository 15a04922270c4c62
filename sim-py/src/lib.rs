//! # navsim (Python)
//!
//! The Rust simulator (`sim/`) from Python, for training and evaluating the lidar agent in
//! `trainer/`. Nothing is re-implemented: worlds come from sim's generator,
//! episodes from sim's sampler with sim::run's substreams, every step runs sim's supervised
//! loop, the expert is sim's, and the metrics are sim's `EpisodeResult`.
//!
//! `Worlds(map_seeds).run(episodes, policy, beams, expert)` runs a batch of episodes in
//! lock-step; `policy(slots, ranges, odometry, goal, expert)` is called once per agent step
//! with the active episodes (arrays as little-endian f32 bytes) and returns their actions.
//! `Worlds.run_deployed(blob, ...)` runs a blob through the deployed path (`sim::run`, what
//! `policy-tools sim --blob` runs), and `replay_blob(blob, ...)` steps policy-core on recorded
//! states, for the action agreement between the trainer and the blob.

// The driver is sim-batch's (a workspace crate, tested there without Python); this crate is
// only the PyO3 layer.
pub use sim_batch::{batch, scan, state_replay};

use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyBytes;
use sim::config::SimConfig;
use sim::world::generate::{generate, GeneratorConfig};
use sim::world::World;

use batch::{run_batch, Decide, EpisodeRef, StepBatch};

fn f32_bytes<'py>(py: Python<'py>, v: &[f32]) -> Bound<'py, PyBytes> {
    let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
    PyBytes::new(py, &bytes)
}

struct PyPolicy<'py> {
    py: Python<'py>,
    policy: &'py Bound<'py, PyAny>,
}

impl Decide for PyPolicy<'_> {
    type Error = PyErr;

    fn decide(&mut self, b: &StepBatch<'_>) -> PyResult<Vec<usize>> {
        let py = self.py;
        self.policy
            .call1((
                b.slots.to_vec(),
                f32_bytes(py, b.ranges),
                f32_bytes(py, b.odometry),
                f32_bytes(py, b.goal),
                b.expert.map(<[usize]>::to_vec),
            ))?
            .extract()
    }
}

/// Generated floor plans (sim's generator, named `gen{seed}` as `policy-tools sim` names
/// them) and the simulation config.
#[pyclass(module = "navsim")]
struct Worlds {
    worlds: Vec<World>,
    sim: SimConfig,
}

#[pymethods]
impl Worlds {
    #[new]
    #[pyo3(signature = (map_seeds, config_json = None))]
    fn new(map_seeds: Vec<u64>, config_json: Option<&str>) -> PyResult<Self> {
        let sim = match config_json {
            Some(text) => SimConfig::from_json(text)
                .map_err(|e| PyValueError::new_err(format!("sim config: {e}")))?,
            None => SimConfig::default(),
        };
        let worlds = map_seeds
            .iter()
            .map(|&seed| {
                World::new(
                    format!("gen{seed}"),
                    generate(seed, &GeneratorConfig::default()),
                    &sim.robot,
                )
            })
            .collect();
        Ok(Worlds { worlds, sim })
    }

    fn __len__(&self) -> usize {
        self.worlds.len()
    }

    fn config_json(&self) -> String {
        self.sim.to_json()
    }

    /// The sim's lidar beam count (the policy's beams must divide it).
    fn sim_beams(&self) -> usize {
        self.sim.lidar.beams
    }

    /// World `index`'s true grid: (width, height, resolution, origin x, origin y, one byte
    /// per cell row-major from the origin's corner, 1 = occupied).
    fn grid<'py>(
        &self,
        py: Python<'py>,
        index: usize,
    ) -> PyResult<(usize, usize, f64, f64, f64, Bound<'py, PyBytes>)> {
        let w = self
            .worlds
            .get(index)
            .ok_or_else(|| PyValueError::new_err(format!("world {index}: no such world")))?;
        let g = &w.grid;
        let cells: Vec<u8> = (0..g.height() as isize)
            .flat_map(|y| (0..g.width() as isize).map(move |x| (x, y)))
            .map(|c| u8::from(g.is_occupied(c)))
            .collect();
        let o = g.origin();
        Ok((
            g.width(),
            g.height(),
            g.resolution(),
            o.x,
            o.y,
            PyBytes::new(py, &cells),
        ))
    }

    /// The blob through the deployed path (host link, firmware-bridge's controller with the
    /// supervisor, policy-core), `sim::run` as `policy-tools sim --blob` runs it: episode i
    /// on world i % len from `seed`'s substreams. Returns the report as JSON; with `png`, a
    /// picture of each of the first `pictures` episodes goes into that folder.
    #[pyo3(signature = (blob, seed, episodes, drop = 0.0, corrupt = 0.0, png = None, pictures = 0))]
    #[allow(clippy::too_many_arguments)]
    fn run_deployed(
        &self,
        blob: &[u8],
        seed: u64,
        episodes: usize,
        drop: f32,
        corrupt: f32,
        png: Option<String>,
        pictures: usize,
    ) -> PyResult<String> {
        let buf = policy_core::AlignedBuf::from_bytes(blob);
        let model = policy_core::Model::from_bytes(buf.as_bytes())
            .map_err(|e| PyValueError::new_err(format!("blob: {e}")))?;
        let rc = sim::run::RunConfig {
            link_faults: link_model::FaultRates {
                drop,
                corrupt,
                ..Default::default()
            },
            ..sim::run::RunConfig::new(self.sim, sim::run::AgentKind::Policy, episodes, seed)
        };
        let v_max = rc.supervisor.limits.v_max;
        let mut png_error = None;
        let report = sim::run::run(&self.worlds, &rc, Some(&model), |ep| {
            if let Some(dir) = &png {
                if ep.result.index < pictures {
                    let path = std::path::Path::new(dir)
                        .join(format!("episode_{:04}.png", ep.result.index));
                    if let Err(e) = sim::render::episode_picture(ep, v_max).save(&path) {
                        png_error.get_or_insert(format!("{}: {e}", path.display()));
                    }
                }
            }
        })
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
        if let Some(e) = png_error {
            return Err(PyValueError::new_err(e));
        }
        Ok(report.to_json())
    }

    /// Runs `episodes` ((world, seed, index) each) to the end; returns the outcomes as JSON.
    #[pyo3(signature = (episodes, policy, beams, expert = false))]
    fn run(
        &self,
        py: Python<'_>,
        episodes: Vec<(usize, u64, u64)>,
        policy: Bound<'_, PyAny>,
        beams: usize,
        expert: bool,
    ) -> PyResult<String> {
        let refs: Vec<EpisodeRef> = episodes
            .iter()
            .map(|&(world, seed, index)| EpisodeRef { world, seed, index })
            .collect();
        let mut decide = PyPolicy {
            py,
            policy: &policy,
        };
        match run_batch(&self.worlds, &self.sim, &refs, beams, expert, &mut decide) {
            Ok(out) => serde_json::to_string(&out)
                .map_err(|e| PyValueError::new_err(format!("outcomes: {e}"))),
            Err(batch::BatchError::Decide(e)) => Err(e),
            Err(e) => Err(PyValueError::new_err(e.to_string())),
        }
    }
}

fn f32s(name: &str, bytes: &[u8], per_row: usize, rows: usize) -> PyResult<Vec<f32>> {
    if bytes.len() != 4 * per_row * rows {
        return Err(PyValueError::new_err(format!(
            "{name}: {} bytes, expected {rows} x {per_row} f32",
            bytes.len()
        )));
    }
    Ok(bytes
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect())
}

/// Steps policy-core (the blob) on recorded states: per step the link ranges (f32 m, as the
/// controller widens the Scan), the raw odometry, the episode's polar goal, whether it starts
/// an episode, and the previous action fed (teacher forcing; `num_actions` for none). Returns
/// policy-core's action per step.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
fn replay_blob(
    blob: &[u8],
    ranges: &[u8],
    odometry: &[u8],
    goal: &[u8],
    episode_start: Vec<bool>,
    prev_action: Vec<usize>,
) -> PyResult<Vec<usize>> {
    let t = episode_start.len();
    let buf = policy_core::AlignedBuf::from_bytes(blob);
    let model = policy_core::Model::from_bytes(buf.as_bytes())
        .map_err(|e| PyValueError::new_err(format!("blob: {e}")))?;
    let beams = model.config().tokens;
    let steps = state_replay::Steps {
        ranges: &f32s("ranges", ranges, beams, t)?,
        odometry: &f32s("odometry", odometry, 5, t)?,
        goal: &f32s("goal", goal, 2, t)?,
        episode_start: &episode_start,
        prev_action: &prev_action,
    };
    state_replay::replay(&model, &steps).map_err(|e| PyValueError::new_err(e.to_string()))
}

#[pymodule]
fn navsim(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Worlds>()?;
    m.add_function(wrap_pyfunction!(replay_blob, m)?)?;
    m.add("REWARD_SUCCESS", batch::REWARD_SUCCESS)?;
    m.add("REWARD_PROGRESS", batch::REWARD_PROGRESS)?;
    m.add("REWARD_SLACK", batch::REWARD_SLACK)?;
    m.add("REWARD_COLLISION", batch::REWARD_COLLISION)?;
    Ok(())
}
