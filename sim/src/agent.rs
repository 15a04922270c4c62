//! The reference agents (`expert`, `stop`, `random`): each picks one of the action table's
//! entries per agent step, as the policy does, so they run under the same supervisor and
//! motion model and show that the world, the dynamics and the metrics are sane.
//!
//! The expert is privileged (true pose, the goal's geodesic field). Each step it re-plans the
//! shortest path from where the robot is and heads for its first vertex: it turns in place
//! when the heading error is large, creeps when it is moderate, and otherwise takes the
//! fastest speed that neither touches an obstacle nor overshoots the goal, with the turn that
//! best lines the robot up. Speed and turn are judged by rolling out a copy of the supervisor
//! and the drive (the motion model) for one agent step followed by a full stop.

use firmware_bridge::supervisor::{Source, Supervisor};
use firmware_bridge::wire::LidarSummary;
use firmware_bridge::Instant;
use nalgebra::Isometry2;
use seeded::Rng;

use crate::config::{DT, TICKS_PER_STEP};
use crate::episode::EpisodeSpec;
use crate::motion::integrate;
use crate::robot::Robot;
use crate::world::path_length;
use crate::world::World;

/// (v, w) per action, from the blob (or the paper's table).
#[derive(Clone, Debug, PartialEq)]
pub struct ActionTable {
    pub actions: Vec<(f32, f32)>,
}

impl ActionTable {
    /// The paper's 28 actions, v-major.
    pub fn paper() -> Self {
        ActionTable {
            actions: seeded::PAPER_ACTIONS.iter().map(|a| (a[0], a[1])).collect(),
        }
    }

    pub fn from_model(model: &policy_core::Model<'_>) -> Self {
        ActionTable {
            actions: (0..model.config().num_actions)
                .filter_map(|a| model.action_velocity(a))
                .collect(),
        }
    }

    /// The first (0, 0) action.
    pub fn stop(&self) -> Option<usize> {
        self.actions.iter().position(|&a| a == (0.0, 0.0))
    }
}

/// What a reference agent may look at (all of it privileged but the odometry).
pub struct Observation<'a> {
    pub world: &'a World,
    pub spec: &'a EpisodeSpec,
    pub robot: &'a Robot,
    pub supervisor: &'a Supervisor,
    pub scan: LidarSummary,
    pub now: Instant,
}

pub trait Agent {
    /// The action for this agent step.
    fn act(&mut self, obs: &Observation<'_>) -> usize;
}

pub struct StopAgent {
    pub stop: usize,
}

impl Agent for StopAgent {
    fn act(&mut self, _: &Observation<'_>) -> usize {
        self.stop
    }
}

/// Uniform over the whole table, stop included (as Habitat's random baseline).
pub struct RandomAgent {
    pub actions: usize,
    pub rng: Rng,
}

impl Agent for RandomAgent {
    fn act(&mut self, _: &Observation<'_>) -> usize {
        self.rng.below(self.actions.max(1))
    }
}

pub struct Expert {
    pub table: ActionTable,
    pub stop: usize,
    /// Distance to the goal at which the expert takes the stop action (m).
    pub stop_radius: f64,
}

/// Ticks of full stop after a candidate step, enough to come to rest from full speed.
const BRAKE_TICKS: u32 = 30;
/// Heading errors (rad) above which the expert turns in place, or creeps.
const TURN_IN_PLACE: f64 = 0.7;
const CREEP: f64 = 0.35;

fn wrap(a: f64) -> f64 {
    a.sin().atan2(a.cos())
}

/// Where a rollout ends.
struct Rollout {
    /// Pose after the agent step.
    after: Isometry2<f64>,
    /// Distance covered until rest when the step is followed by a stop.
    to_rest: f64,
    /// Some tick put the disc into an obstacle.
    touches: bool,
}

impl Expert {
    pub fn new(table: ActionTable, success_radius: f64) -> Option<Self> {
        let stop = table.stop()?;
        Some(Expert {
            table,
            stop,
            stop_radius: 0.75 * success_radius,
        })
    }

    /// One agent step with `target` and then a full stop, through a copy of the supervisor
    /// (fed as the real one is, with the latest scan) and of the drive.
    fn rollout(obs: &Observation<'_>, target: (f32, f32)) -> Rollout {
        let footprint = &obs.world.footprint;
        let mut sup = obs.supervisor.clone();
        let mut drive = obs.robot.drive;
        let mut pose = obs.robot.pose;
        let mut after = pose;
        let mut to_rest = 0.0;
        let mut touches = false;
        let mut now = obs.now;
        for k in 0..TICKS_PER_STEP + BRAKE_TICKS {
            for s in [Source::Frame, Source::Odometry, Source::Heartbeat] {
                sup.feed(s, now);
            }
            sup.set_scan(obs.scan, now);
            let t = if k < TICKS_PER_STEP {
                target
            } else {
                (0.0, 0.0)
            };
            let cmd = sup.update(Some(t), true, now);
            let [(v0, w0), (v1, w1)] = drive.step(f64::from(cmd.v), f64::from(cmd.w));
            let next = integrate(&pose, 0.5 * (v0 + v1), 0.5 * (w0 + w1), DT);
            to_rest += (next.translation.vector - pose.translation.vector).norm();
            pose = next;
            let q = pose.translation.vector;
            touches |= footprint.is_occupied(footprint.cell_of(q));
            if k + 1 == TICKS_PER_STEP {
                after = pose;
            }
            now = Instant::from_micros(now.micros() + 33_333);
        }
        Rollout {
            after,
            to_rest,
            touches,
        }
    }
}

impl Agent for Expert {
    fn act(&mut self, obs: &Observation<'_>) -> usize {
        let here = obs.robot.position();
        if (here - obs.spec.goal).norm() <= self.stop_radius {
            return self.stop;
        }
        // Re-plan from where the robot is: the first vertex of the shortest path is the
        // point to head for, its length what is left to drive.
        let field = &obs.spec.field;
        let path = field
            .shortest_path_from_near(here, obs.spec.goal)
            .unwrap_or_else(|| vec![here, obs.spec.goal]);
        let carrot = path
            .iter()
            .skip(1)
            .find(|v| (*v - here).norm() > 0.05)
            .copied()
            .unwrap_or(obs.spec.goal);
        let left = path_length(&path);
        let heading_error = |pose: &Isometry2<f64>| {
            let d = carrot - pose.translation.vector;
            wrap(d.y.atan2(d.x) - pose.rotation.angle()).abs()
        };
        let err = heading_error(&obs.robot.pose);
        let v_cap = if err > TURN_IN_PLACE {
            0.0
        } else if err > CREEP {
            0.25
        } else {
            f32::INFINITY
        };
        // The fastest speed allowed, then the turn that best lines up with the carrot; a
        // speed is allowed when it neither touches an obstacle nor overshoots the goal (the
        // slowest forward speed is always allowed to creep on).
        let mut speeds: Vec<f32> = self
            .table
            .actions
            .iter()
            .map(|a| a.0)
            .filter(|&v| v >= 0.0 && v <= v_cap)
            .collect();
        speeds.sort_by(|a, b| b.total_cmp(a));
        speeds.dedup();
        let slowest_forward = speeds
            .iter()
            .copied()
            .filter(|&v| v > 0.0)
            .fold(f32::INFINITY, f32::min);
        let mut fallback = None;
        for v in speeds {
            let mut best: Option<(f64, usize)> = None;
            for (i, &a) in self.table.actions.iter().enumerate() {
                if a.0 != v || i == self.stop {
                    continue;
                }
                let r = Self::rollout(obs, a);
                let e = heading_error(&r.after);
                if r.touches {
                    fallback = fallback.or(Some(i));
                    continue;
                }
                if v > 0.0 && v != slowest_forward && r.to_rest > left - 0.05 {
                    continue;
                }
                if best.is_none_or(|(b, _)| e < b) {
                    best = Some((e, i));
                }
            }
            if let Some((_, i)) = best {
                return i;
            }
        }
        fallback.unwrap_or(self.stop)
    }
}
