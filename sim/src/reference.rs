//! The loop for the built-in agents: the agent's action, held for one agent step, goes
//! through firmware-bridge's supervisor (the same limiter and lidar zones the controller
//! runs, fed from the simulated scan every tick) to the wheels.

use firmware_bridge::supervisor::{Source, Supervisor, SupervisorConfig};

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

pub fn run_reference(
    plant: &mut Plant<'_>,
    agent: &mut dyn Agent,
    table: &ActionTable,
    supervisor: SupervisorConfig,
    max_steps: u32,
) -> Ending {
    let mut sup = Supervisor::new(supervisor);
    let stop = table.stop();
    for step in 0..max_steps {
        let mut now = plant.now();
        let (scan, new) = plant.lidar();
        sup.feed(Source::Odometry, now);
        sup.feed(Source::Heartbeat, now);
        if new {
            sup.set_scan(scan, now);
        }
        let action = agent.act(&Observation {
            world: plant.world,
            spec: plant.spec,
            robot: &plant.robot,
            supervisor: &sup,
            scan,
            now,
        });
        if Some(action) == stop {
            return Ending {
                stopped: true,
                steps: step + 1,
                time: plant.seconds(),
                final_distance: plant.goal_distance(),
            };
        }
        let target = table.actions.get(action).copied().unwrap_or((0.0, 0.0));
        sup.feed(Source::Frame, now);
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
    }
    Ending {
        stopped: false,
        steps: max_steps,
        time: plant.seconds(),
        final_distance: plant.goal_distance(),
    }
}
