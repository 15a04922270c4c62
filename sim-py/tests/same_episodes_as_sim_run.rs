//! The binding's episodes are sim::run's: the expert driven through `run_batch` (in one
//! lock-step batch) gives the very results `policy-tools sim --agent expert` reports.

use navsim::batch::{run_batch, Decide, EpisodeRef, StepBatch};
use sim::config::SimConfig;
use sim::episode::World;
use sim::host_link::LinkFaults;
use sim::run::{run, AgentKind, RunConfig};
use sim::world::generate::{generate, GeneratorConfig};

struct FollowExpert {
    calls: usize,
}

impl Decide for FollowExpert {
    type Error = String;

    fn decide(&mut self, b: &StepBatch<'_>) -> Result<Vec<usize>, String> {
        self.calls += 1;
        assert_eq!(b.ranges.len(), b.slots.len() * 72);
        assert_eq!(b.odometry.len(), b.slots.len() * 5);
        assert!(b.ranges.iter().all(|&r| (0.0..=8.0).contains(&r)));
        b.expert.map(<[usize]>::to_vec).ok_or("no expert".into())
    }
}

#[test]
fn expert_through_the_batch_equals_sim_run() {
    let sim = SimConfig::default();
    let seed = 7;
    let worlds: Vec<World> = (0..3)
        .map(|k| {
            World::new(
                format!("gen{}", seed + k),
                generate(seed + k, &GeneratorConfig::default()),
                &sim.robot,
            )
        })
        .collect();
    let rc = RunConfig {
        sim,
        supervisor: sim.supervisor(),
        agent: AgentKind::Expert,
        episodes: 6,
        seed,
        link_faults: LinkFaults::default(),
    };
    let reference = run(&worlds, &rc, None, |_| {}).unwrap();
    let episodes: Vec<EpisodeRef> = (0..6)
        .map(|i| EpisodeRef {
            world: i % 3,
            seed,
            index: i as u64,
        })
        .collect();
    let mut d = FollowExpert { calls: 0 };
    let out = run_batch(&worlds, &sim, &episodes, 72, true, &mut d).unwrap();
    for (o, r) in out.iter().zip(&reference.episodes) {
        assert_eq!(o.result.as_ref(), Some(r));
        assert_eq!(o.actions, o.expert);
        assert_eq!(o.rewards.len(), r.steps as usize);
    }
    let longest = reference.episodes.iter().map(|r| r.steps).max().unwrap();
    assert_eq!(d.calls, longest as usize);
    // The progress reward sums to about 2.5 x the geodesic of a successful episode.
    let o = &out[0];
    let total: f32 = o.rewards.iter().sum();
    let r = o.result.as_ref().unwrap();
    assert!(r.success);
    let expect = 2.5 * r.geodesic as f32 - 0.01 * r.steps as f32;
    assert!((total - expect).abs() < 0.5, "{total} vs {expect}");
}
