//! The robot never penetrates an obstacle, whatever it is commanded, on random maps.

use nalgebra::{Isometry2, Vector2};
use proptest::prelude::*;
use sim::config::SimConfig;
use sim::robot::Robot;
use sim::world::generate::{generate, GeneratorConfig};
use test_support::Rng;

/// Independent of `Grid::disc_hits`: no point of the disc (rings of samples) in an occupied cell.
fn overlaps(g: &sim::world::Grid, p: Vector2<f64>, r: f64) -> bool {
    (0..=8).any(|ring| {
        let rr = r * ring as f64 / 8.0 * (1.0 - 1e-9);
        (0..64).any(|k| {
            let a = k as f64 * std::f64::consts::TAU / 64.0;
            g.is_occupied(g.cell_of(p + Vector2::new(a.cos(), a.sin()) * rr))
        })
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    #[test]
    fn never_inside_an_obstacle(seed in 0u64..1000, cmd_seed in any::<u64>()) {
        let gen = GeneratorConfig { min_size: 6.0, max_size: 9.0, ..GeneratorConfig::default() };
        let g = generate(seed, &gen);
        let c = SimConfig::default();
        let inflated = g.inflate(c.robot.radius);
        let mut rng = Rng::new(cmd_seed);
        let free: Vec<_> = inflated.cells().filter(|&cell| !inflated.is_occupied(cell)).collect();
        prop_assume!(!free.is_empty());
        let start = g.center(free[rng.below(free.len())]);
        let mut robot = Robot::new(
            Isometry2::new(start, f64::from(rng.uniform()) * 3.1),
            c.robot.radius,
            &c.motion,
            c.odometry,
        );
        let mut blocked = 0;
        for t in 0..600 {
            // Full speed ahead or reverse, any turn: the worst a broken agent could ask.
            let v = f64::from(rng.uniform()) * 0.9 + 0.3;
            let w = f64::from(rng.uniform()) * 3.0;
            let tick = robot.tick(&g, v, w, &mut rng);
            blocked += u32::from(tick.blocked);
            prop_assert!(!overlaps(&g, robot.position(), c.robot.radius), "tick {t} at {:?}", robot.position());
        }
        prop_assert!(robot.contacts <= blocked);
    }
}

#[test]
fn driving_into_a_wall_counts_one_contact_and_goes_on() {
    let mut g = sim::world::Grid::new(100, 60, 0.05, Vector2::zeros());
    g.fill_box(3.0, 0.0, 3.2, 3.0, true);
    let c = SimConfig::default();
    let mut robot = Robot::new(
        Isometry2::new(Vector2::new(1.0, 1.5), 0.0),
        0.2,
        &c.motion,
        c.odometry,
    );
    let mut rng = Rng::new(5);
    for _ in 0..150 {
        robot.tick(&g, 0.7, 0.0, &mut rng);
    }
    assert_eq!(robot.contacts, 1);
    let x = robot.position().x;
    assert!(x > 2.7 && x < 2.8, "{x}");
    // Turning away and driving on: free again, no new contact.
    for _ in 0..30 {
        robot.tick(&g, 0.0, 3.0, &mut rng);
    }
    for _ in 0..30 {
        robot.tick(&g, 0.5, 0.0, &mut rng);
    }
    assert_eq!(robot.contacts, 1);
    assert!(robot.position().x < 2.7);
}
