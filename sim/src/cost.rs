//! The simulation's own cost per agent step: physics, lidar at its rate, the supervisor, the
//! trace; no agent and no policy. The floor it is held to is a fraction of a policy step
//! (`policy-tools sim --bench` times both in one run).

use firmware_bridge::supervisor::{Source, Supervisor};
use seeded::Rng;
use serde::Serialize;

use crate::config::{SimConfig, TICKS_PER_STEP};
use crate::episode::sample;
use crate::plant::Plant;
use crate::world::World;

#[derive(Clone, Copy, Debug, Serialize)]
pub struct SimCost {
    pub agent_steps: u64,
    /// Wall time per agent step (us).
    pub wall_us: f64,
    /// This thread's CPU time per agent step (us), when /proc gives it: the machine may be
    /// shared, and the CPU time is the simulation's cost.
    pub cpu_us: Option<f64>,
    /// Lidar scans per agent step at the configured rate.
    pub scans_per_step: f64,
}

/// This thread's CPU time (s), from /proc (Linux): `schedstat`'s run time in nanoseconds
/// (`stat`'s 10 ms clock ticks are too coarse for one episode).
pub fn thread_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = stat.split_whitespace().next()?.parse().ok()?;
    Some(ns * 1e-9)
}

/// `episodes` episodes of `steps` agent steps in `world`, driven by a fixed pattern of
/// commands (straight runs and turns, so contacts happen too) through the supervisor.
/// `None` if no episode can be drawn in `world`.
pub fn measure(world: &World, c: &SimConfig, episodes: usize, steps: u32) -> Option<SimCost> {
    let mut rng = Rng::new(4);
    let mut agent_steps = 0u64;
    let mut wall = std::time::Duration::ZERO;
    let mut cpu = Some(0.0);
    let mut scans = 0u64;
    for _ in 0..episodes {
        let spec = sample(world, &c.episode, &mut rng)?;
        let mut plant = Plant::new(world, &spec, c, Rng::new(5));
        let mut sup = Supervisor::new(c.supervisor());
        let (t0, c0) = (std::time::Instant::now(), thread_cpu_seconds());
        for step in 0..steps {
            let target = if step % 7 < 4 { (0.7, 0.0) } else { (0.2, 2.0) };
            sup.feed(Source::Frame, plant.now());
            for _ in 0..TICKS_PER_STEP {
                let now = plant.now();
                let (scan, new) = plant.lidar();
                sup.feed(Source::Odometry, now);
                sup.feed(Source::Heartbeat, now);
                if new {
                    sup.set_scan(scan, now);
                    scans += 1;
                }
                let s = sup.update(Some(target), true, now);
                plant.step((s.v, s.w), s.faults);
            }
            agent_steps += 1;
        }
        wall += t0.elapsed();
        cpu = match (cpu, c0, thread_cpu_seconds()) {
            (Some(sum), Some(a), Some(b)) => Some(sum + b - a),
            _ => None,
        };
    }
    let n = agent_steps.max(1) as f64;
    Some(SimCost {
        agent_steps,
        wall_us: wall.as_secs_f64() * 1e6 / n,
        cpu_us: cpu.map(|s| s * 1e6 / n),
        scans_per_step: scans as f64 / n,
    })
}
