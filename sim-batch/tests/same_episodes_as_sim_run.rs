//! The binding's episodes are sim's: the expert driven through `run_batch` (in one lock-step
//! batch) gives the very results of sim's own episode loop (`run_reference`, what
//! `policy-tools sim --agent expert` runs), on the same substreams, with the plant keeping its
//! full scans as the deployed lidar agent's plant does (`sim::deployed`).

use sim::agent::{ActionTable, Expert};
use sim::config::SimConfig;
use sim::episode::sample;
use sim::metrics::{EpisodeResult, MinTime};
use sim::noise::substream;
use sim::plant::Plant;
use sim::reference::run_reference;
use sim::run::episode_result;
use sim::world::generate::{generate, GeneratorConfig};
use sim::world::World;
use sim_batch::batch::{run_batch, Decide, EpisodeRef, StepBatch};

/// `sim::run`'s expert loop over `episodes`, the plant keeping its ranges.
fn reference(worlds: &[World], sim: &SimConfig, seed: u64, episodes: usize) -> Vec<EpisodeResult> {
    let table = ActionTable::paper();
    let supervisor = sim.supervisor();
    let min_time = MinTime::new(&sim.motion, &supervisor.limits, 120.0);
    (0..episodes)
        .map(|i| {
            let world = &worlds[i % worlds.len()];
            let spec = sample(world, &sim.episode, &mut substream(seed, 3 * i as u64)).unwrap();
            let mut plant = Plant::new(world, &spec, sim, substream(seed, 3 * i as u64 + 1));
            plant.keep_ranges();
            let mut expert = Expert::new(table.clone(), sim.episode.success_radius).unwrap();
            let ending = run_reference(
                &mut plant,
                &mut expert,
                &table,
                supervisor,
                sim.episode.max_steps,
            );
            episode_result(i, world, &spec, &plant, &ending, sim, &min_time)
        })
        .collect()
}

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
    let reference = reference(&worlds, &sim, seed, 6);
    let episodes: Vec<EpisodeRef> = (0..6)
        .map(|i| EpisodeRef {
            world: i % 3,
            seed,
            index: i as u64,
        })
        .collect();
    let mut d = FollowExpert { calls: 0 };
    let out = run_batch(&worlds, &sim, &episodes, 72, true, &mut d).unwrap();
    for (o, r) in out.iter().zip(&reference) {
        assert_eq!(o.result.as_ref(), Some(r));
        assert_eq!(o.actions, o.expert);
        assert_eq!(o.rewards.len(), r.steps as usize);
    }
    let longest = reference.iter().map(|r| r.steps).max().unwrap();
    assert_eq!(d.calls, longest as usize);
    // The paper's reward sums, over a successful episode, to about its geodesic (the progress)
    // less the slack, plus the success bonus on the last step.
    let o = &out[0];
    let total: f32 = o.rewards.iter().sum();
    let r = o.result.as_ref().unwrap();
    assert!(r.success);
    let expect = r.geodesic as f32 - 0.01 * r.steps as f32 + 2.5;
    assert!((total - expect).abs() < 0.3, "{total} vs {expect}");
    assert!(
        *o.rewards.last().unwrap() > 2.0,
        "the success bonus on the stop"
    );
}
