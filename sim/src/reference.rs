//! The loop for the built-in agents: the agent's action, held for one agent step, goes
//! through firmware-bridge's supervisor (the same limiter and lidar zones the controller
//! runs, fed from the simulated scan every tick) to the wheels.
//!
//! [`SupervisedLoop`] is that loop one agent step at a time, so a caller that decides in
//! batches (the Python binding, `sim-py/`) drives the same code as [`run_reference`].

use firmware_bridge::supervisor::{Source, Supervisor, SupervisorConfig};
use firmware_bridge::wire::LidarSummary;
use firmware_bridge::Instant;

use crate::agent::{ActionTable, Agent, Observation};
use crate::config::TICKS_PER_STEP;
use crate::plant::Plant;

/// How an episode ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ending {
    /// The agent took the stop action (else the step limit cut it).
    pub stopped: bool,
    /// Agent steps taken, the stop action included.
    pub steps: u32,
    /// Time of the stop action, or of the cut (s).
    pub time: f64,
    /// True distance to the goal then.
    pub final_distance: f64,
}

impl Ending {
    /// The episode ending now, at `plant`'s time and true distance, after `steps` agent steps.
    pub fn now(plant: &Plant<'_>, stopped: bool, steps: u32) -> Self {
        Ending {
            stopped,
            steps,
            time: plant.seconds(),
            final_distance: plant.goal_distance(),
        }
    }
}

/// One episode's supervisor and step count, between agent decisions.
pub struct SupervisedLoop {
    pub supervisor: Supervisor,
    stop: Option<usize>,
    max_steps: u32,
    step: u32,
}

impl SupervisedLoop {
    pub fn new(table: &ActionTable, supervisor: SupervisorConfig, max_steps: u32) -> Self {
        SupervisedLoop {
            supervisor: Supervisor::new(supervisor),
            stop: table.stop(),
            max_steps,
            step: 0,
        }
    }

    /// Agent steps taken so far.
    pub fn steps(&self) -> u32 {
        self.step
    }

    /// Feeds the supervisor at the start of an agent step; returns the scan it holds and the
    /// time, what the agent decides on. `None` once the step limit is reached.
    pub fn observe(&mut self, plant: &mut Plant<'_>) -> Option<(LidarSummary, Instant)> {
        if self.step >= self.max_steps {
            return None;
        }
        let now = plant.now();
        let (scan, new) = plant.lidar();
        self.supervisor.feed(Source::Odometry, now);
        self.supervisor.feed(Source::Heartbeat, now);
        if new {
            self.supervisor.set_scan(scan, now);
        }
        Some((scan, now))
    }

    /// Takes `action` after [`observe`](Self::observe): the stop action ends the episode,
    /// any other is held for one agent step. Returns the ending when the episode is over.
    pub fn act(
        &mut self,
        plant: &mut Plant<'_>,
        table: &ActionTable,
        action: usize,
        now: Instant,
    ) -> Option<Ending> {
        self.step += 1;
        if Some(action) == self.stop {
            return Some(Ending::now(plant, true, self.step));
        }
        let target = table.actions.get(action).copied().unwrap_or((0.0, 0.0));
        let sup = &mut self.supervisor;
        sup.feed(Source::Frame, now);
        let mut now = now;
        for k in 0..TICKS_PER_STEP {
            if k > 0 {
                now = plant.now();
                let (scan, new) = plant.lidar();
                sup.feed(Source::Odometry, now);
                sup.feed(Source::Heartbeat, now);
                if new {
                    sup.set_scan(scan, now);
                }
            }
            let s = sup.update(Some(target), true, now);
            plant.step((s.v, s.w), s.faults);
        }
        (self.step >= self.max_steps).then(|| Ending::now(plant, false, self.max_steps))
    }
}

pub fn run_reference(
    plant: &mut Plant<'_>,
    agent: &mut dyn Agent,
    table: &ActionTable,
    supervisor: SupervisorConfig,
    max_steps: u32,
) -> Ending {
    let mut lp = SupervisedLoop::new(table, supervisor, max_steps);
    while let Some((scan, now)) = lp.observe(plant) {
        let action = agent.act(&Observation {
            world: plant.world,
            spec: plant.spec,
            robot: &plant.robot,
            supervisor: &lp.supervisor,
            scan,
            now,
        });
        if let Some(ending) = lp.act(plant, table, action, now) {
            return ending;
        }
    }
    Ending::now(plant, false, max_steps)
}
