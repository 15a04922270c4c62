//! Episodes in lock-step: every agent step the active episodes are observed together, one
//! decision call returns their actions, and each action runs through sim's
//! [`SupervisedLoop`] (the supervisor, the motion model, collisions) exactly as
//! `policy-tools sim --agent expert` runs the built-in agents. Episode `index` of run `seed`
//! draws its task and noise from the same substreams as `sim::run`, so an episode here is the
//! episode of the same index there.

use std::fmt;

use nalgebra::Vector2;
use serde::Serialize;
use sim::agent::{ActionTable, Agent, Expert, Observation};
use sim::config::SimConfig;
use sim::episode::{sample, EpisodeSpec};
use sim::metrics::{EpisodeResult, MinTime};
use sim::noise::substream;
use sim::plant::Plant;
use sim::reference::{Ending, SupervisedLoop};
use sim::run::episode_result;
use sim::world::DistanceField;
use sim::world::World;

use crate::scan::policy_scan;

/// The paper's reward, `r_t = R 1[success] - dGeo_t - lambda - C 1[collision]` (dGeo_t the
/// step's change of the geodesic distance to the goal, so progress earns it): R = 2.5 on the
/// step that ends the episode in success, the progress in metres at weight 1, a slack of 0.01
/// per step and 0.1 per collision (which does not end the episode).
pub const REWARD_SUCCESS: f64 = 2.5;
pub const REWARD_PROGRESS: f64 = 1.0;
pub const REWARD_SLACK: f64 = 0.01;
pub const REWARD_COLLISION: f64 = 0.1;

/// Which episode: the world (index into the worlds), the run's seed, the episode's index.
#[derive(Clone, Copy, Debug)]
pub struct EpisodeRef {
    pub world: usize,
    pub seed: u64,
    pub index: u64,
}

/// What one decision sees for the active episodes, row-major, one row per entry of `slots`.
pub struct StepBatch<'a> {
    /// Positions of the active episodes in the request.
    pub slots: &'a [usize],
    /// `slots.len() x beams` link ranges (m).
    pub ranges: &'a [f32],
    /// `slots.len() x 5` odometry as the link carries it: x, y, theta, v, w.
    pub odometry: &'a [f32],
    /// `slots.len() x 2` the polar goal from the start pose (r, phi), as the link carries it.
    pub goal: &'a [f32],
    /// The expert's action per active episode, when asked for.
    pub expert: Option<&'a [usize]>,
}

pub trait Decide {
    type Error;
    /// One action per active episode.
    fn decide(&mut self, batch: &StepBatch<'_>) -> Result<Vec<usize>, Self::Error>;
}

#[derive(Debug)]
pub enum BatchError<E> {
    NoWorld {
        world: usize,
    },
    NoEpisode {
        map: String,
        index: u64,
    },
    BeamCount {
        beams: usize,
        sim_beams: usize,
    },
    /// The decision returned the wrong number of actions.
    ActionCount {
        expected: usize,
        got: usize,
    },
    BadAction {
        action: usize,
        actions: usize,
    },
    NoStopAction,
    Decide(E),
}

impl<E: fmt::Display> fmt::Display for BatchError<E> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BatchError::NoWorld { world } => write!(f, "episode world {world}: no such world"),
            BatchError::NoEpisode { map, index } => {
                write!(f, "map {map}, episode {index}: no start/goal pair in range")
            }
            BatchError::BeamCount { beams, sim_beams } => {
                write!(f, "beams {beams} does not divide the sim's {sim_beams}")
            }
            BatchError::ActionCount { expected, got } => {
                write!(
                    f,
                    "the policy returned {got} actions for {expected} episodes"
                )
            }
            BatchError::BadAction { action, actions } => {
                write!(f, "action {action} out of the table's {actions}")
            }
            BatchError::NoStopAction => write!(f, "the action table has no stop action"),
            BatchError::Decide(e) => write!(f, "policy: {e}"),
        }
    }
}

/// One finished episode: the metrics, and per agent step the action taken, its reward, the
/// expert's action (when asked for) and the true pose before it.
#[derive(Clone, Debug, Serialize)]
pub struct Outcome {
    /// Set when the episode has ended.
    pub result: Option<EpisodeResult>,
    pub actions: Vec<usize>,
    pub rewards: Vec<f32>,
    pub expert: Vec<usize>,
    pub poses: Vec<[f32; 3]>,
}

/// The geodesic distance to the goal from `p`; from inside the planner's margin, through the
/// nearest cell within 0.5 m that has one (as the expert re-plans).
pub fn geodesic_near(field: &DistanceField, p: Vector2<f64>) -> f64 {
    let d = field.at(p);
    if d.is_finite() {
        return d;
    }
    let g = field.grid();
    let c = g.cell_of(p);
    let reach = (0.5 / g.resolution()).ceil() as isize;
    let mut best = f64::INFINITY;
    for dy in -reach..=reach {
        for dx in -reach..=reach {
            let n = (c.0 + dx, c.1 + dy);
            best = best.min(field.at_cell(n) + (g.center(n) - p).norm());
        }
    }
    best
}

struct Slot<'w> {
    index: u64,
    world: &'w World,
    plant: Plant<'w>,
    lp: SupervisedLoop,
    goal: [f32; 2],
    geodesic: f64,
    out: Outcome,
    done: bool,
}

impl Slot<'_> {
    fn finish(&mut self, ending: &Ending, sim: &SimConfig, min_time: &MinTime) {
        self.out.result = Some(episode_result(
            self.index as usize,
            self.world,
            self.plant.spec,
            &self.plant,
            ending,
            sim,
            min_time,
        ));
        self.done = true;
    }
}

fn wrap(a: f64) -> f64 {
    a.sin().atan2(a.cos())
}

/// Runs `episodes` to the end in lock-step, `beams` ranges per scan for the policy.
pub fn run_batch<D: Decide>(
    worlds: &[World],
    sim: &SimConfig,
    episodes: &[EpisodeRef],
    beams: usize,
    with_expert: bool,
    decide: &mut D,
) -> Result<Vec<Outcome>, BatchError<D::Error>> {
    if beams == 0 || !sim.lidar.beams.is_multiple_of(beams) {
        return Err(BatchError::BeamCount {
            beams,
            sim_beams: sim.lidar.beams,
        });
    }
    let table = ActionTable::paper();
    let mut expert =
        Expert::new(table.clone(), sim.episode.success_radius).ok_or(BatchError::NoStopAction)?;
    let supervisor = sim.supervisor();
    let min_time = MinTime::new(&sim.motion, &supervisor.limits, 120.0);
    let mut specs: Vec<(&World, EpisodeSpec)> = Vec::with_capacity(episodes.len());
    for e in episodes {
        let world = worlds
            .get(e.world)
            .ok_or(BatchError::NoWorld { world: e.world })?;
        let mut rng = substream(e.seed, 3 * e.index);
        let spec = sample(world, &sim.episode, &mut rng).ok_or_else(|| BatchError::NoEpisode {
            map: world.name.clone(),
            index: e.index,
        })?;
        specs.push((world, spec));
    }
    let mut slots: Vec<Slot<'_>> = specs
        .iter()
        .zip(episodes)
        .map(|((world, spec), e)| {
            let mut plant = Plant::new(world, spec, sim, substream(e.seed, 3 * e.index + 1));
            // The policy sees the plant's latest 10 Hz scan, as on the deployed path
            // (`sim::deployed`): the same ranges the supervisor's summary is made from.
            plant.keep_ranges();
            let d = spec.goal - spec.start.translation.vector;
            let goal = [
                d.norm() as f32,
                wrap(d.y.atan2(d.x) - spec.start.rotation.angle()) as f32,
            ];
            Slot {
                index: e.index,
                world,
                geodesic: geodesic_near(&spec.field, spec.start.translation.vector),
                plant,
                lp: SupervisedLoop::new(&table, supervisor, sim.episode.max_steps),
                goal,
                out: Outcome {
                    result: None,
                    actions: Vec::new(),
                    rewards: Vec::new(),
                    expert: Vec::new(),
                    poses: Vec::new(),
                },
                done: false,
            }
        })
        .collect();

    let mut active = Vec::new();
    let mut ranges = Vec::new();
    let mut odometry = Vec::new();
    let mut goal = Vec::new();
    let mut experts = Vec::new();
    let mut times = Vec::new();
    loop {
        active.clear();
        ranges.clear();
        odometry.clear();
        goal.clear();
        experts.clear();
        times.clear();
        for (k, s) in slots.iter_mut().enumerate() {
            if s.done {
                continue;
            }
            let Some((scan, now)) = s.lp.observe(&mut s.plant) else {
                // A step limit of zero: cut before any step, as `run_reference` does.
                let ending = Ending::now(&s.plant, false, 0);
                s.finish(&ending, sim, &min_time);
                continue;
            };
            let pose = s.plant.robot.pose;
            ranges.extend(policy_scan(s.plant.last_ranges(), beams).unwrap_or_default());
            let o = s.plant.odometry();
            odometry.extend([o.x, o.y, o.theta, o.v, o.w].map(|v| v as f32));
            goal.extend(s.goal);
            if with_expert {
                experts.push(expert.act(&Observation {
                    world: s.plant.world,
                    spec: s.plant.spec,
                    robot: &s.plant.robot,
                    supervisor: &s.lp.supervisor,
                    scan,
                    now,
                }));
            }
            let t = pose.translation.vector;
            s.out
                .poses
                .push([t.x as f32, t.y as f32, pose.rotation.angle() as f32]);
            active.push(k);
            times.push(now);
        }
        if active.is_empty() {
            break;
        }
        let actions = decide
            .decide(&StepBatch {
                slots: &active,
                ranges: &ranges,
                odometry: &odometry,
                goal: &goal,
                expert: with_expert.then_some(&experts[..]),
            })
            .map_err(BatchError::Decide)?;
        if actions.len() != active.len() {
            return Err(BatchError::ActionCount {
                expected: active.len(),
                got: actions.len(),
            });
        }
        for (j, (&k, &a)) in active.iter().zip(&actions).enumerate() {
            if a >= table.actions.len() {
                return Err(BatchError::BadAction {
                    action: a,
                    actions: table.actions.len(),
                });
            }
            let s = &mut slots[k];
            let contacts = s.plant.robot.contacts;
            let ending = s.lp.act(&mut s.plant, &table, a, times[j]);
            let after = geodesic_near(&s.plant.spec.field, s.plant.robot.position());
            let mut progress = s.geodesic - after;
            if !progress.is_finite() {
                progress = 0.0;
            }
            s.geodesic = after;
            let collided = s.plant.robot.contacts > contacts;
            let reward = REWARD_PROGRESS * progress
                - REWARD_SLACK
                - if collided { REWARD_COLLISION } else { 0.0 };
            s.out.actions.push(a);
            s.out.rewards.push(reward as f32);
            if with_expert {
                s.out.expert.push(experts[j]);
            }
            if let Some(ending) = ending {
                s.finish(&ending, sim, &min_time);
                if s.out.result.as_ref().is_some_and(|r| r.success) {
                    if let Some(last) = s.out.rewards.last_mut() {
                        *last += REWARD_SUCCESS as f32;
                    }
                }
            }
        }
    }
    Ok(slots.into_iter().map(|s| s.out).collect())
}
