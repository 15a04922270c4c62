//! A lidar blob through the deployed path: the sim's scan, reduced to the blob's beams, goes
//! over the link as a `Scan`, the controller (supervisor on) steps on it, and every action it
//! took equals policy-core stepped directly on the same scan and odometry. Runs repeat
//! exactly.

use policy_core::{Episode, Features, Model, PolarGoal};
use sim::config::SimConfig;
use sim::deployed::{Deployed, DeployedStep, Deployment, PolicyError, Synthetic};
use sim::episode::sample;
use sim::noise::substream;
use sim::plant::Plant;
use sim::reference::Ending;
use sim::world::generate::{generate, GeneratorConfig};
use sim::world::World;

const BEAMS: usize = test_support::LIDAR_BEAMS;

/// The deployed path on a clean link, `seed` for its (unused) dice.
fn deploy(
    plant: &mut Plant<'_>,
    model: &Model<'_>,
    sim: &SimConfig,
    max_steps: u32,
    seed: u64,
) -> Result<Deployed, PolicyError> {
    let deployment = Deployment {
        model,
        supervisor: sim.supervisor(),
        max_steps,
        line: None,
        faults: Default::default(),
        seed,
    };
    deployment.run(plant, &mut Synthetic { model, seed })
}

fn episode(
    model: &Model<'_>,
    world: &World,
    sim: &SimConfig,
    i: u64,
) -> (Ending, Vec<DeployedStep>, PolarGoal) {
    let mut rng = substream(5, 3 * i);
    let spec = sample(world, &sim.episode, &mut rng).expect("an episode");
    let mut plant = Plant::new(world, &spec, sim, substream(5, 3 * i + 1));
    let Deployed { ending, steps, .. } = deploy(&mut plant, model, sim, 30, i).unwrap();
    let d = spec.goal - spec.start.translation.vector;
    let phi = d.y.atan2(d.x) - spec.start.rotation.angle();
    let goal = PolarGoal {
        r: d.norm() as f32,
        phi: phi.sin().atan2(phi.cos()) as f32,
    };
    (ending, steps, goal)
}

#[test]
fn a_lidar_blob_drives_on_the_scan_exactly_as_policy_core_steps() {
    let blob = test_support::lidar_blob();
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let sim = SimConfig::default();
    let world = World::new("g", generate(4, &GeneratorConfig::default()), &sim.robot);
    let req = model.requirements();
    let mut total = 0;
    for i in 0..3 {
        let (ending, steps, goal) = episode(&model, &world, &sim, i);
        let (again, steps_again, _) = episode(&model, &world, &sim, i);
        assert_eq!(steps, steps_again, "episode {i} repeats");
        assert_eq!(ending.steps, again.steps);
        assert_eq!(ending.time, again.time);
        assert!(steps.len() >= 10, "episode {i}: only {} steps", steps.len());
        // policy-core on the same inputs, in the same order.
        let mut scratch = vec![0f32; req.scratch_f32];
        let mut hidden = vec![0f32; req.hidden_f32];
        let mut ep = Episode::new(model.config(), &mut hidden).unwrap();
        ep.start(goal).unwrap();
        for s in &steps {
            assert_eq!(s.scan_mm.len(), BEAMS);
            let metres: Vec<f32> = s.scan_mm.iter().map(|&mm| f32::from(mm) / 1000.0).collect();
            let out = model
                .step(
                    &mut scratch,
                    &mut ep,
                    Features::F32(&metres),
                    &s.odometry.into(),
                )
                .unwrap();
            assert_eq!(out.action, s.action, "episode {i}, frame {}", s.frame);
        }
        // The scans vary along the way, so the policy's input really is the lidar.
        assert!(steps.windows(2).any(|w| w[0].scan_mm != w[1].scan_mm));
        total += steps.len();
    }
    assert!(total >= 30);
}

#[test]
fn a_sim_lidar_that_does_not_reduce_to_the_blob_is_an_error() {
    let blob = test_support::lidar_blob();
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let mut sim = SimConfig::default();
    sim.lidar.beams = 100;
    let world = World::new("g", generate(4, &GeneratorConfig::default()), &sim.robot);
    let mut rng = substream(5, 0);
    let spec = sample(&world, &sim.episode, &mut rng).unwrap();
    let mut plant = Plant::new(&world, &spec, &sim, substream(5, 1));
    let err = deploy(&mut plant, &model, &sim, 5, 0).unwrap_err();
    assert!(err.to_string().contains("100 lidar beams"), "{err}");
}
