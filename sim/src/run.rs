//! Many episodes, one report: worlds in turn, each episode drawn from its own substream of the
//! run's seed (so episode i is the same whatever else runs), the chosen agent in the loop, and
//! the per-episode results with their aggregates, serialisable as JSON. Nothing in the report
//! depends on the wall clock: the same seed gives the same bytes.

use std::fmt;

use firmware_bridge::supervisor::SupervisorConfig;
use link_model::{FaultRates, LineSpec};
use policy_core::Model;
use serde::Serialize;

use crate::agent::{ActionTable, Agent, Expert, RandomAgent, StopAgent};
use crate::config::SimConfig;
use crate::deployed::{Deployment, FeatureSource, PolicyError, Synthetic};
use crate::episode::{sample, EpisodeSpec};
use crate::metrics::{spl_sct, Aggregate, EpisodeResult, MinTime};
use crate::noise::substream;
use crate::observer::{Observer, Unobserved};
use crate::plant::{Plant, TickRecord};
use crate::reference::{run_reference, Ending};
use crate::rest::coast_to_rest;
use crate::stages::Stages;
use crate::world::World;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum AgentKind {
    Expert,
    Stop,
    Random,
    Policy,
}

impl AgentKind {
    pub fn name(self) -> &'static str {
        match self {
            AgentKind::Expert => "expert",
            AgentKind::Stop => "stop",
            AgentKind::Random => "random",
            AgentKind::Policy => "policy",
        }
    }
}

#[derive(Clone, Copy, Debug)]
pub struct RunConfig {
    pub sim: SimConfig,
    pub supervisor: SupervisorConfig,
    pub agent: AgentKind,
    pub episodes: usize,
    pub seed: u64,
    /// The policy's link: per-packet faults (`--link-faults`) and the physical line under
    /// them (`--link`; `None`: an instant pipe).
    pub link_faults: FaultRates,
    pub line: Option<LineSpec>,
}

impl RunConfig {
    /// `episodes` episodes of `agent` from `seed` in `sim`, under the supervisor `sim`
    /// configures, over a clean link.
    pub fn new(sim: SimConfig, agent: AgentKind, episodes: usize, seed: u64) -> Self {
        RunConfig {
            sim,
            supervisor: sim.supervisor(),
            agent,
            episodes,
            seed,
            link_faults: FaultRates::default(),
            line: None,
        }
    }
}

#[derive(Debug)]
pub enum SimError {
    /// No start/goal pair in range could be drawn on this map.
    NoEpisode {
        map: String,
    },
    NoWorlds,
    /// The action table has no (0, 0) stop action.
    NoStopAction,
    /// The policy agent needs a blob.
    NoModel,
    Policy(PolicyError),
}

impl fmt::Display for SimError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SimError::NoEpisode { map } => {
                write!(f, "map {map}: no start/goal pair in the geodesic range")
            }
            SimError::NoWorlds => write!(f, "no maps to run on"),
            SimError::NoStopAction => write!(f, "the action table has no (0, 0) stop action"),
            SimError::NoModel => write!(f, "--agent policy needs --blob"),
            SimError::Policy(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for SimError {}

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub agent: AgentKind,
    pub seed: u64,
    pub config: SimConfig,
    pub aggregate: Aggregate,
    pub episodes: Vec<EpisodeResult>,
}

impl Report {
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}

/// One finished episode with what a picture needs.
pub struct EpisodeRun<'a> {
    pub world: &'a World,
    pub spec: &'a EpisodeSpec,
    pub result: &'a EpisodeResult,
    pub trace: &'a [TickRecord],
}

fn agent_for(
    kind: AgentKind,
    table: &ActionTable,
    rc: &RunConfig,
    index: usize,
) -> Result<Box<dyn Agent>, SimError> {
    let stop = table.stop().ok_or(SimError::NoStopAction)?;
    Ok(match kind {
        AgentKind::Expert => Box::new(
            Expert::new(table.clone(), rc.sim.episode.success_radius)
                .ok_or(SimError::NoStopAction)?,
        ),
        AgentKind::Stop => Box::new(StopAgent { stop }),
        AgentKind::Random | AgentKind::Policy => Box::new(RandomAgent {
            actions: table.actions.len(),
            rng: substream(rc.seed, 3 * index as u64 + 2),
        }),
    })
}

/// The metrics of one finished episode (SR, SPL, SCT, contacts, speed, interventions), all
/// at the stop decision, and where the robot comes to rest after it (a coast of a copy of
/// the robot, `rest::coast_to_rest`: `plant` is left as it is).
pub fn episode_result(
    index: usize,
    world: &World,
    spec: &EpisodeSpec,
    plant: &Plant<'_>,
    ending: &Ending,
    sim: &SimConfig,
    min_time: &MinTime,
) -> EpisodeResult {
    let success = ending.stopped && ending.final_distance <= sim.episode.success_radius;
    let rest = coast_to_rest(plant, &sim.supervisor().limits);
    let length = plant.robot.travelled;
    let c_star = min_time.for_length(spec.geodesic);
    let (spl, sct) = spl_sct(success, length, spec.geodesic, ending.time, c_star);
    let s = spec.start.translation.vector;
    EpisodeResult {
        index,
        map: world.name.clone(),
        start: [s.x, s.y, spec.start.rotation.angle()],
        goal: [spec.goal.x, spec.goal.y],
        geodesic: spec.geodesic,
        success,
        final_distance: ending.final_distance,
        rest_distance: rest.distance,
        success_at_rest: ending.stopped && rest.distance <= sim.episode.success_radius,
        stopped: ending.stopped,
        steps: ending.steps,
        time: ending.time,
        path_length: length,
        min_time: c_star,
        spl,
        sct,
        contacts: plant.robot.contacts,
        mean_speed: if ending.time > 0.0 {
            length / ending.time
        } else {
            0.0
        },
        interventions: plant.trace.iter().filter(|t| t.intervened).count() as u32,
    }
}

/// Runs `rc.episodes` episodes over `worlds`, calling `on_episode` after each.
pub fn run(
    worlds: &[World],
    rc: &RunConfig,
    model: Option<&Model<'_>>,
    on_episode: impl FnMut(&EpisodeRun<'_>),
) -> Result<Report, SimError> {
    run_with_features(worlds, rc, model, None, on_episode)
}

/// [`run`] with the policy's features from `features` (synthetic ones when `None`).
pub fn run_with_features(
    worlds: &[World],
    rc: &RunConfig,
    model: Option<&Model<'_>>,
    features: Option<&mut dyn FeatureSource>,
    on_episode: impl FnMut(&EpisodeRun<'_>),
) -> Result<Report, SimError> {
    run_observed(worlds, rc, model, features, &mut Unobserved, on_episode)
}

/// [`run_with_features`], with `observer` shown each episode (the policy's deployed path as
/// it runs; a reference agent's episodes only start and finish).
pub fn run_observed(
    worlds: &[World],
    rc: &RunConfig,
    model: Option<&Model<'_>>,
    mut features: Option<&mut dyn FeatureSource>,
    observer: &mut dyn Observer,
    mut on_episode: impl FnMut(&EpisodeRun<'_>),
) -> Result<Report, SimError> {
    let observer = std::cell::RefCell::new(observer);
    let table = model.map_or_else(ActionTable::paper, ActionTable::from_model);
    let max_steps = rc.sim.episode.max_steps;
    let episode = |i: usize, plant: &mut Plant<'_>| -> Result<Ending, SimError> {
        let mut observer = observer.borrow_mut();
        observer.episode(i, plant);
        Ok(match rc.agent {
            AgentKind::Policy => {
                let model = model.ok_or(SimError::NoModel)?;
                let seed = rc.seed ^ i as u64;
                let mut synthetic = Synthetic { model, seed };
                let source: &mut dyn FeatureSource = match features.as_deref_mut() {
                    Some(f) => f,
                    None => &mut synthetic,
                };
                let deployment = Deployment {
                    model,
                    supervisor: rc.supervisor,
                    max_steps,
                    faults: rc.link_faults,
                    line: rc.line,
                    seed,
                };
                let mut stages = Stages::default();
                let ending = deployment
                    .run_observed(plant, source, &mut stages, *observer)
                    .map_err(SimError::Policy)?
                    .ending;
                observer.stages(&stages);
                ending
            }
            kind => {
                let mut agent = agent_for(kind, &table, rc, i)?;
                run_reference(plant, agent.as_mut(), &table, rc.supervisor, max_steps)
            }
        })
    };
    run_episodes_with(worlds, rc, episode, |run| {
        observer.borrow_mut().finished(run.result);
        on_episode(run);
    })
}

/// The episodes of `rc` over `worlds` (the same worlds, starts, goals and sensor noise for
/// a seed, whoever drives), each run by `episode` on its plant, `on_episode` called after
/// each. [`run_with_features`] runs the in-process deployment or a reference agent through
/// it; `policy-tools drive` its own in-process run with a stage clock, or the firmware under
/// QEMU, so the reports compare episode for episode.
pub fn run_episodes_with<E: From<SimError>>(
    worlds: &[World],
    rc: &RunConfig,
    mut episode: impl FnMut(usize, &mut Plant<'_>) -> Result<Ending, E>,
    mut on_episode: impl FnMut(&EpisodeRun<'_>),
) -> Result<Report, E> {
    if worlds.is_empty() {
        return Err(SimError::NoWorlds.into());
    }
    let min_time = MinTime::new(&rc.sim.motion, &rc.supervisor.limits, 120.0);
    let mut results = Vec::with_capacity(rc.episodes);
    for i in 0..rc.episodes {
        let world = &worlds[i % worlds.len()];
        let mut rng = substream(rc.seed, 3 * i as u64);
        let spec = sample(world, &rc.sim.episode, &mut rng).ok_or_else(|| SimError::NoEpisode {
            map: world.name.clone(),
        })?;
        let mut plant = Plant::new(world, &spec, &rc.sim, substream(rc.seed, 3 * i as u64 + 1));
        let ending = episode(i, &mut plant)?;
        let result = episode_result(i, world, &spec, &plant, &ending, &rc.sim, &min_time);
        on_episode(&EpisodeRun {
            world,
            spec: &spec,
            result: &result,
            trace: &plant.trace,
        });
        results.push(result);
    }
    Ok(Report {
        agent: rc.agent,
        seed: rc.seed,
        config: rc.sim,
        aggregate: Aggregate::of(&results),
        episodes: results,
    })
}
