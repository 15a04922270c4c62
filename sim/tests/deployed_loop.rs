//! The policy through the deployed path (host encoder -> link -> firmware-bridge Controller
//! with its supervisor -> simulated wheels): the supervisor's velocity and acceleration
//! limits hold at every physics tick, the policy really steps, and link faults only cost
//! frames.

use link_model::FaultRates;
use policy_core::{AlignedBuf, Model, Projector};
use sim::config::{SimConfig, DT};
use sim::deployed::{Deployment, Synthetic};
use sim::run::{run, AgentKind, RunConfig};
use sim::stages::Stages;
use sim::world::generate::{generate, GeneratorConfig};
use sim::world::World;
use test_support::Init;

fn small_model() -> AlignedBuf {
    let config = test_support::small_agent(
        Projector::CrossAttention {
            queries: 2,
            heads: 2,
        },
        16,
        32,
    );
    AlignedBuf::from_bytes(&test_support::random_blob(&config, 7, &Init::DRIVING))
}

fn check_limits(faults: FaultRates) -> (u32, usize) {
    let blob = small_model();
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let sim = SimConfig {
        episode: sim::config::EpisodeConfig {
            max_steps: 60,
            ..Default::default()
        },
        ..SimConfig::default()
    };
    let worlds = vec![World::new(
        "g",
        generate(3, &GeneratorConfig::default()),
        &sim.robot,
    )];
    let rc = RunConfig {
        line: None,
        link_faults: faults,
        ..RunConfig::new(sim, AgentKind::Policy, 3, 9)
    };
    let l = rc.supervisor.limits;
    let mut ticks = 0;
    let mut moving = 0;
    let report = run(&worlds, &rc, Some(&model), |ep| {
        let mut last = (0.0f32, 0.0f32);
        // The supervisor's clock advances 33_333 or 33_334 us per tick.
        let dt = (DT + 1e-6) as f32;
        for t in ep.trace {
            assert!(
                t.cmd_v <= l.v_max + 1e-6 && t.cmd_v >= -l.v_reverse_max - 1e-6,
                "{t:?}"
            );
            assert!(t.cmd_w.abs() <= l.w_max + 1e-5, "{t:?}");
            let (dv, dw) = (t.cmd_v - last.0, t.cmd_w - last.1);
            let v_lim = if t.cmd_v.abs() >= last.0.abs() && t.cmd_v * last.0 >= 0.0 {
                l.v_accel
            } else {
                l.v_decel
            };
            let w_lim = if t.cmd_w.abs() >= last.1.abs() && t.cmd_w * last.1 >= 0.0 {
                l.w_accel
            } else {
                l.w_decel
            };
            assert!(dv.abs() <= v_lim * dt + 1e-5, "dv {dv} at {t:?}");
            assert!(dw.abs() <= w_lim * dt + 1e-4, "dw {dw} at {t:?}");
            moving += usize::from(t.cmd_v.abs() > 0.05 || t.cmd_w.abs() > 0.1);
            last = (t.cmd_v, t.cmd_w);
        }
        ticks += ep.trace.len();
    })
    .unwrap();
    let steps: u32 = report.episodes.iter().map(|e| e.steps).sum();
    assert!(ticks > 0);
    (steps, moving)
}

#[test]
fn supervisor_limits_hold_at_every_tick_in_closed_loop() {
    let (steps, moving) = check_limits(FaultRates::default());
    assert!(steps >= 30, "policy stepped {steps} times");
    assert!(moving > 100, "the robot hardly moved ({moving} ticks)");
}

#[test]
fn limits_hold_over_a_faulty_link() {
    let (steps, _) = check_limits(FaultRates {
        drop: 0.05,
        corrupt: 0.02,
        ..FaultRates::default()
    });
    assert!(steps > 0);
    // Every fault the bridge's injector knows, delays and reordering included.
    let (steps, _) = check_limits(FaultRates {
        drop: 0.05,
        corrupt: 0.02,
        duplicate: 0.05,
        reorder: 0.05,
        delay: 0.05,
        garbage: 0.02,
    });
    assert!(steps > 0);
}

/// Keeps every tick the host's loop shows.
#[derive(Default)]
struct Ticks(Vec<sim::observer::Tick>);

impl sim::observer::Observer for Ticks {
    fn tick(&mut self, tick: &sim::observer::Tick) {
        self.0.push(*tick);
    }
}

/// Ctrl-C while the robot drives: the host keeps sending odometry while its Stop goes out, and
/// each tick's reading is the one sent at that tick (a new seq, the wheels' own position), not
/// the last one from before the stop.
#[test]
fn odometry_follows_the_wheels_while_the_stop_goes_out() {
    let blob = small_model();
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let sim = SimConfig::default();
    let world = World::new("g", generate(3, &GeneratorConfig::default()), &sim.robot);
    let spec = sim::episode::sample(&world, &sim.episode, &mut sim::noise::substream(9, 0))
        .expect("an episode");
    let mut plant = sim::plant::Plant::new(&world, &spec, &sim, sim::noise::substream(9, 1));
    let deployment = Deployment {
        model: &model,
        supervisor: sim.supervisor(),
        max_steps: 60,
        line: None,
        faults: FaultRates::default(),
        seed: 3,
    };
    let stop_at = 45;
    let mut ticks = Ticks::default();
    let deployed = deployment
        .run_with(
            &mut plant,
            &mut Synthetic {
                model: &model,
                seed: 3,
            },
            &mut Stages::default(),
            &mut ticks,
            &|tick| tick >= stop_at,
        )
        .unwrap();
    assert!(deployed.interrupted.is_some(), "{:?}", deployed.ending);
    let ticks = ticks.0;
    let stop = ticks.len().min(stop_at as usize);
    assert!(
        ticks.len() > stop,
        "no tick after the stop ({})",
        ticks.len()
    );
    let before = ticks[stop - 1];
    assert!(
        before.command.v.abs() > 0.05,
        "not driving at the stop: {before:?}"
    );
    for pair in ticks.windows(2) {
        assert!(pair[1].odometry.seq > pair[0].odometry.seq, "{pair:?}");
    }
    // The wheels still move while the Stop ramps them down: the readings move with them.
    let after = ticks[ticks.len() - 1];
    assert!(
        (after.odometry.x, after.odometry.y) != (before.odometry.x, before.odometry.y),
        "{before:?} -> {after:?}"
    );
}
