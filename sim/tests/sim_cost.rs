//! The simulation's own cost per agent step (physics, lidar, supervisor; no agent), reported
//! with `cargo test -p sim --test sim_cost -- --ignored --nocapture`. Ignored by default: a
//! timing, not a check, on a shared machine. `policy-tools sim --bench` puts the same number
//! next to a paper-size policy step.

use sim::config::SimConfig;
use sim::cost::{measure, thread_cpu_seconds};
use sim::episode::sample;
use sim::plant::Plant;
use sim::world::generate::{generate, GeneratorConfig};
use sim::world::World;
use test_support::Rng;

#[test]
#[ignore]
fn cost_per_agent_step() {
    let c = SimConfig::default();
    let world = World::new("g", generate(1, &GeneratorConfig::default()), &c.robot);
    let cost = measure(&world, &c, 20, 100).unwrap();
    println!(
        "sim cost: {:.1} us wall, {:.1} us CPU per agent step ({} steps, 10 physics ticks, {:.2} lidar summaries of {} beams)",
        cost.wall_us,
        cost.cpu_us.unwrap_or(f64::NAN),
        cost.agent_steps,
        cost.scans_per_step,
        c.lidar.beams
    );
    let mut rng = Rng::new(4);
    let (t, c0) = (
        std::time::Instant::now(),
        thread_cpu_seconds().unwrap_or(0.0),
    );
    let spec = sample(&world, &c.episode, &mut rng).unwrap();
    println!(
        "episode set-up (sampling, geodesic field, shortest path): {:.1} ms wall, {:.1} ms CPU",
        t.elapsed().as_secs_f64() * 1e3,
        (thread_cpu_seconds().unwrap_or(0.0) - c0) * 1e3
    );
    let mut plant = Plant::new(&world, &spec, &c, Rng::new(5));
    let (t, c0) = (
        std::time::Instant::now(),
        thread_cpu_seconds().unwrap_or(0.0),
    );
    for _ in 0..2000 {
        std::hint::black_box(plant.scan());
    }
    println!(
        "one {}-beam summary: {:.1} us wall, {:.1} us CPU",
        c.lidar.beams,
        t.elapsed().as_secs_f64() * 1e6 / 2000.0,
        (thread_cpu_seconds().unwrap_or(0.0) - c0) * 1e6 / 2000.0
    );
    assert!(cost.wall_us > 0.0);
}
