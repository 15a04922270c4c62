//! Episodes end to end with the reference agents: the expert succeeds efficiently, the stop
//! agent never does, the expert drives a straight free line at SPL 1, and the same seed
//! gives the same JSON.

use nalgebra::{Isometry2, Vector2};
use sim::agent::{ActionTable, Expert};
use sim::config::SimConfig;
use sim::episode::EpisodeSpec;
use sim::plant::Plant;
use sim::reference::run_reference;
use sim::run::{run, AgentKind, RunConfig};
use sim::world::generate::{generate, GeneratorConfig};
use sim::world::World;
use sim::world::{path_length, DistanceField, Grid};
use test_support::Rng;

fn worlds(n: u64) -> Vec<World> {
    let c = SimConfig::default();
    (0..n)
        .map(|k| {
            World::new(
                format!("gen{k}"),
                generate(k, &GeneratorConfig::default()),
                &c.robot,
            )
        })
        .collect()
}

fn config(agent: AgentKind, episodes: usize, seed: u64) -> RunConfig {
    RunConfig::new(SimConfig::default(), agent, episodes, seed)
}

#[test]
fn expert_succeeds_and_stop_agent_never_does() {
    let w = worlds(4);
    let r = run(&w, &config(AgentKind::Expert, 40, 11), None, |_| {}).unwrap();
    let a = r.aggregate;
    for e in r.episodes.iter().filter(|e| !e.success) {
        eprintln!("failed: {e:?}");
    }
    eprintln!("expert: {a:?}");
    assert!(a.sr.mean >= 0.95, "SR {:?}", a.sr);
    assert!(a.spl.mean >= 0.85, "SPL {:?}", a.spl);
    assert!(a.sct.mean > 0.3 && a.sct.mean <= 1.0, "SCT {:?}", a.sct);
    // Where the robot comes to rest: the expert's stop is planned (it rolls out the stop it
    // will make, within 3/4 of the radius), so it stays inside the radius at rest too; it
    // does stop moving, up to the full-speed overshoot (0.194 m at 0.7 m/s, tests/rest.rs)
    // from where it decided.
    let worst = r
        .episodes
        .iter()
        .map(|e| (e.rest_distance - e.final_distance).abs())
        .fold(0.0, f64::max);
    eprintln!(
        "expert at rest: SR {:?}, worst rest-stop gap {worst:.4} m",
        a.sr_at_rest
    );
    assert!(a.sr_at_rest.mean >= 0.95, "SR at rest {:?}", a.sr_at_rest);
    assert!(worst > 0.01 && worst < 0.2, "{worst}");
    let s = run(&w, &config(AgentKind::Stop, 20, 11), None, |_| {}).unwrap();
    assert_eq!(s.aggregate.sr.mean, 0.0);
    assert!(s.episodes.iter().all(|e| e.stopped && e.steps == 1));
}

#[test]
fn expert_drives_a_straight_free_line_at_spl_one() {
    let c = SimConfig::default();
    let world = World::new(
        "hall",
        Grid::new(240, 100, 0.05, Vector2::zeros()),
        &c.robot,
    );
    let (start, goal) = (Vector2::new(1.5, 2.5), Vector2::new(9.5, 2.5));
    let field = DistanceField::new(&world.inflated, goal);
    let shortest_path = field.shortest_path(start, goal).unwrap();
    let spec = EpisodeSpec {
        start: Isometry2::new(start, 0.0),
        goal,
        geodesic: path_length(&shortest_path),
        shortest_path,
        field,
    };
    assert!((spec.geodesic - 8.0).abs() < 1e-9);
    let mut plant = Plant::new(&world, &spec, &c, Rng::new(3));
    let table = ActionTable::paper();
    let mut expert = Expert::new(table.clone(), c.episode.success_radius).unwrap();
    let end = run_reference(&mut plant, &mut expert, &table, c.supervisor(), 200);
    assert!(
        end.stopped && end.final_distance <= c.episode.success_radius,
        "{end:?}"
    );
    let spl = spec.geodesic / plant.robot.travelled.max(spec.geodesic);
    assert!(
        spl > 0.999,
        "SPL {spl}, travelled {}",
        plant.robot.travelled
    );
    assert_eq!(plant.robot.contacts, 0);
}

#[test]
fn same_seed_same_json() {
    let w = worlds(2);
    for agent in [AgentKind::Expert, AgentKind::Random] {
        let a = run(&w, &config(agent, 6, 5), None, |_| {})
            .unwrap()
            .to_json();
        let b = run(&w, &config(agent, 6, 5), None, |_| {})
            .unwrap()
            .to_json();
        assert_eq!(a, b);
        let c = run(&w, &config(agent, 6, 6), None, |_| {})
            .unwrap()
            .to_json();
        assert_ne!(a, c);
    }
}
