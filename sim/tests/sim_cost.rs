//! The simulation's own cost per agent step (physics, lidar, supervisor; no agent), reported
//! with `cargo test -p sim --test sim_cost -- --ignored --nocapture`. Ignored by default: a
//! timing, not a check, on a shared machine.

use firmware_bridge::supervisor::{Source, Supervisor};
use sim::config::{SimConfig, TICKS_PER_STEP};
use sim::episode::{sample, World};
use sim::plant::Plant;
use sim::world::generate::{generate, GeneratorConfig};
use test_support::Rng;

/// This thread's CPU time (user + system), from /proc: the machine is shared, wall time is not
/// the simulation's cost.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/thread-self/stat").unwrap_or_default();
    let fields: Vec<&str> = stat
        .rsplit_once(')')
        .map_or("", |(_, rest)| rest)
        .split_whitespace()
        .collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|f| f.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    // utime and stime are fields 14 and 15 of stat, 11 and 12 after the command name.
    (ticks(11) + ticks(12)) / 100.0
}

#[test]
#[ignore]
fn cost_per_agent_step() {
    let c = SimConfig::default();
    let world = World::new("g", generate(1, &GeneratorConfig::default()), &c.robot);
    let mut rng = Rng::new(4);
    let mut steps = 0u64;
    let mut elapsed = std::time::Duration::ZERO;
    let mut cpu = 0.0;
    for _ in 0..20 {
        let spec = sample(&world, &c.episode, &mut rng).unwrap();
        let mut plant = Plant::new(&world, &spec, &c, Rng::new(5));
        let mut sup = Supervisor::new(c.supervisor());
        let (t, c0) = (std::time::Instant::now(), cpu_seconds());
        for step in 0..100u32 {
            let target = if step % 7 < 4 { (0.7, 0.0) } else { (0.2, 2.0) };
            sup.feed(Source::Frame, plant.now());
            for _ in 0..TICKS_PER_STEP {
                let now = plant.now();
                let (scan, new) = plant.lidar();
                sup.feed(Source::Odometry, now);
                sup.feed(Source::Heartbeat, now);
                if new {
                    sup.set_scan(scan, now);
                }
                let s = sup.update(Some(target), true, now);
                plant.step((s.v, s.w), s.faults);
            }
            steps += 1;
        }
        elapsed += t.elapsed();
        cpu += cpu_seconds() - c0;
    }
    let us = elapsed.as_secs_f64() * 1e6 / steps as f64;
    let cpu_us = cpu * 1e6 / steps as f64;
    println!("sim cost: {us:.1} us wall, {cpu_us:.1} us CPU per agent step ({steps} steps, 10 physics ticks, 3.3 lidar scans of 360 beams)");
    let (t, c0) = (std::time::Instant::now(), cpu_seconds());
    let spec = sample(&world, &c.episode, &mut rng).unwrap();
    println!(
        "episode set-up (sampling, geodesic field, shortest path): {:.1} ms wall, {:.1} ms CPU",
        t.elapsed().as_secs_f64() * 1e3,
        (cpu_seconds() - c0) * 1e3
    );
    let mut plant = Plant::new(&world, &spec, &c, Rng::new(5));
    let (t, c0) = (std::time::Instant::now(), cpu_seconds());
    for _ in 0..2000 {
        std::hint::black_box(plant.scan());
    }
    println!(
        "one 360-beam scan: {:.1} us wall, {:.1} us CPU",
        t.elapsed().as_secs_f64() * 1e6 / 2000.0,
        (cpu_seconds() - c0) * 1e6 / 2000.0
    );
    assert!(us > 0.0);
}
