//! Where the robot comes to rest after its stop: a robot stopping at full speed carries on
//! along its heading by the supervisor's braking distance plus the drive's lag, exactly where
//! the real supervisor, kept running after the stop, brings it; one already at rest stays
//! where it stopped.

use firmware_bridge::supervisor::Source;
use nalgebra::{Isometry2, Vector2};
use sim::agent::ActionTable;
use sim::config::{SimConfig, DT};
use sim::episode::EpisodeSpec;
use sim::metrics::{EpisodeResult, MinTime};
use sim::plant::Plant;
use sim::reference::{Ending, SupervisedLoop};
use sim::rest::{coast_to_rest, REST_SPEED};
use sim::run::{episode_result, run, AgentKind, RunConfig};
use sim::world::generate::{generate, GeneratorConfig};
use sim::world::{path_length, DistanceField, Grid, World};
use test_support::Rng;

fn hall(c: &SimConfig) -> World {
    World::new(
        "hall",
        Grid::new(240, 100, 0.05, Vector2::zeros()),
        &c.robot,
    )
}

fn spec_from(world: &World, goal: Vector2<f64>) -> EpisodeSpec {
    let start = Vector2::new(1.5, 2.5);
    let field = DistanceField::new(&world.inflated, goal);
    let shortest_path = field.shortest_path(start, goal).unwrap();
    EpisodeSpec {
        start: Isometry2::new(start, 0.0),
        goal,
        geodesic: path_length(&shortest_path),
        shortest_path,
        field,
    }
}

/// `drive` agent steps of `action`, then the stop action.
fn drive_then_stop(
    plant: &mut Plant<'_>,
    c: &SimConfig,
    action: usize,
    drive: u32,
) -> (Ending, SupervisedLoop) {
    let table = ActionTable::paper();
    let stop = table.stop().unwrap();
    let mut lp = SupervisedLoop::new(&table, c.supervisor(), 300);
    for k in 0..=drive {
        let (_, now) = lp.observe(plant).unwrap();
        let a = if k == drive { stop } else { action };
        if let Some(ending) = lp.act(plant, &table, a, now) {
            return (ending, lp);
        }
    }
    unreachable!("the stop action ends the episode")
}

fn result(
    world: &World,
    spec: &EpisodeSpec,
    plant: &Plant<'_>,
    e: &Ending,
    c: &SimConfig,
) -> EpisodeResult {
    let min_time = MinTime::new(&c.motion, &c.supervisor().limits, 120.0);
    episode_result(0, world, spec, plant, e, c, &min_time)
}

#[test]
fn a_stop_at_full_speed_comes_to_rest_a_braking_distance_on() {
    let c = SimConfig::default();
    let world = hall(&c);
    let spec = spec_from(&world, Vector2::new(9.5, 2.5));
    let mut plant = Plant::new(&world, &spec, &c, Rng::new(3));
    let table = ActionTable::paper();
    let full = table.actions.iter().position(|&a| a == (0.7, 0.0)).unwrap();
    let (ending, mut lp) = drive_then_stop(&mut plant, &c, full, 15);
    let (v0, _) = plant.robot.drive.velocity();
    assert!((v0 - 0.7).abs() < 1e-3, "v at the stop {v0}");
    let r = result(&world, &spec, &plant, &ending, &c);
    let stop_at = plant.robot.position();
    assert_eq!(r.final_distance, ending.final_distance);
    assert_eq!(r.final_distance, (stop_at - spec.goal).norm());

    // About v^2 / (2 a) at the supervisor's deceleration; the drive's brake response trails
    // the limiter's ramp by its lag 2 zeta / omega, v times that further; and the limiter
    // lowers the command at the start of each tick, half a tick ahead of a continuous ramp.
    let limits = c.supervisor().limits;
    let brake = c.motion.linear.brake;
    let braking = v0 * v0 / (2.0 * f64::from(limits.v_decel));
    let lag = v0 * 2.0 * brake.damping / brake.natural_freq;
    let hold = v0 * DT / 2.0;
    let overshoot = r.final_distance - r.rest_distance;
    eprintln!("overshoot {overshoot:.4} m: braking {braking:.4} + lag {lag:.4} - hold {hold:.4}");
    assert!(
        (overshoot - (braking + lag - hold)).abs() < 0.002,
        "overshoot {overshoot} vs {braking} + {lag} - {hold}"
    );
    assert!(r.success_at_rest == r.success && !r.success);
    // Along the heading: the goal lies straight ahead.
    let rest = coast_to_rest(&plant, &limits);
    assert!(rest.at_rest);
    assert_eq!(rest.distance, r.rest_distance);
    assert!((rest.position.y - stop_at.y).abs() < 1e-9);
    assert!((rest.position.x - stop_at.x - overshoot).abs() < 1e-9);

    // A stop decided 0.15 m past the goal succeeds; where the robot comes to rest, 0.34 m
    // past it, does not.
    let past = spec_from(&world, Vector2::new(stop_at.x - 0.15, stop_at.y));
    let mut again = Plant::new(&world, &past, &c, Rng::new(3));
    let (e, _) = drive_then_stop(&mut again, &c, full, 15);
    let p = result(&world, &past, &again, &e, &c);
    assert!((p.final_distance - 0.15).abs() < 1e-9, "{p:?}");
    assert!(p.success && !p.success_at_rest, "{p:?}");
    assert!((p.rest_distance - 0.15 - overshoot).abs() < 1e-9, "{p:?}");

    // The coast is what the loop's own supervisor does when it goes on after the stop: its
    // target zero, the lidar zones and the watchdog fed as every tick.
    let trace = plant.trace.len();
    let sup = &mut lp.supervisor;
    for _ in 0..rest.ticks {
        let now = plant.now();
        let (scan, new) = plant.lidar();
        sup.feed(Source::Odometry, now);
        sup.feed(Source::Heartbeat, now);
        if new {
            sup.set_scan(scan, now);
        }
        let s = sup.update(Some((0.0, 0.0)), true, now);
        plant.step((s.v, s.w), s.faults);
    }
    assert_eq!(plant.robot.position(), rest.position);
    let (v, w) = plant.robot.drive.velocity();
    assert!(v.abs() < REST_SPEED && w.abs() < REST_SPEED);
    assert_eq!(plant.trace.last().map(|t| t.cmd_v), Some(0.0));
    assert!(plant.trace.len() > trace);
}

#[test]
fn a_stop_at_rest_is_where_it_stays() {
    let c = SimConfig::default();
    let world = hall(&c);
    let spec = spec_from(&world, Vector2::new(1.6, 2.5));
    // The stop action first: the robot never moved.
    let mut plant = Plant::new(&world, &spec, &c, Rng::new(5));
    let (ending, _) = drive_then_stop(&mut plant, &c, 0, 0);
    let r = result(&world, &spec, &plant, &ending, &c);
    assert_eq!(r.rest_distance, r.final_distance);
    assert!(r.success && r.success_at_rest);

    // The stop agent over generated worlds: never moved, so every rest is its stop.
    let worlds: Vec<World> = (0..3)
        .map(|k| {
            World::new(
                format!("gen{k}"),
                generate(k, &GeneratorConfig::default()),
                &c.robot,
            )
        })
        .collect();
    let report = run(
        &worlds,
        &RunConfig::new(c, AgentKind::Stop, 6, 4),
        None,
        |_| {},
    )
    .unwrap();
    for e in &report.episodes {
        assert_eq!(e.rest_distance, e.final_distance, "{e:?}");
        assert_eq!(e.success_at_rest, e.success);
    }
}
