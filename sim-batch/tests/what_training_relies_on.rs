//! What the trainer (`trainer/lidar_sim.py`, `eval_lidar.py`, through sim-py's `navsim`)
//! takes from the batch driver, checked in Rust so CI needs no Python:
//! - a policy driving through the batch on its rows (ranges, odometry, goal per active slot)
//!   is replayed step for step by `state_replay` on the recorded states (the evaluation's
//!   action agreement is that replay against the trainer's own actions);
//! - an episode's outcome does not depend on the episodes beside it in the batch (training
//!   batches are drawn at random, the evaluation's are fixed);
//! - the outcome's JSON carries the fields the trainer reads, the rest distance beside the
//!   stop decision's, and success at rest is the stop with the rest inside the radius;
//! - a bad request is an error the binding raises, not a panic.

use policy_core::{Episode, Features, Model, Odometry, PolarGoal};
use sim::agent::ActionTable;
use sim::config::SimConfig;
use sim::world::generate::{generate, GeneratorConfig};
use sim::world::World;
use sim_batch::batch::{run_batch, BatchError, Decide, EpisodeRef, Outcome, StepBatch};
use sim_batch::state_replay::{replay, Steps};

const BEAMS: usize = test_support::LIDAR_BEAMS;

fn worlds(sim: &SimConfig) -> Vec<World> {
    (0..3)
        .map(|k| {
            World::new(
                format!("gen{}", 40 + k),
                generate(40 + k, &GeneratorConfig::default()),
                &sim.robot,
            )
        })
        .collect()
}

fn sim() -> SimConfig {
    let mut sim = SimConfig::default();
    sim.episode.max_steps = 40;
    sim
}

fn refs(indices: impl IntoIterator<Item = u64>) -> Vec<EpisodeRef> {
    indices
        .into_iter()
        .map(|index| EpisodeRef {
            world: index as usize % 3,
            seed: 9,
            index,
        })
        .collect()
}

/// One recorded step of one episode, as the trainer's `EpisodeLog` keeps it.
#[derive(Clone, Debug, PartialEq)]
struct Row {
    ranges: Vec<f32>,
    odometry: [f32; 5],
    goal: [f32; 2],
    action: usize,
}

/// policy-core as the trainer's `AgentDriver` is laid out: one recurrent state per episode
/// of the request, started on the goal of its first row, stepped on its rows.
struct CoreDriver<'m, 'b, 'h> {
    model: &'m Model<'b>,
    scratch: Vec<f32>,
    episodes: Vec<Episode<'h>>,
    rows: Vec<Vec<Row>>,
}

impl Decide for CoreDriver<'_, '_, '_> {
    type Error = String;

    fn decide(&mut self, b: &StepBatch<'_>) -> Result<Vec<usize>, String> {
        let n = b.slots.len();
        if b.ranges.len() != n * BEAMS || b.odometry.len() != n * 5 || b.goal.len() != n * 2 {
            return Err(format!("rows for {n} slots: {}", b.ranges.len()));
        }
        let mut actions = Vec::with_capacity(n);
        for (j, &k) in b.slots.iter().enumerate() {
            let ranges = &b.ranges[BEAMS * j..BEAMS * (j + 1)];
            let o = &b.odometry[5 * j..5 * j + 5];
            let g = [b.goal[2 * j], b.goal[2 * j + 1]];
            let ep = &mut self.episodes[k];
            if !ep.is_started() {
                ep.start(PolarGoal { r: g[0], phi: g[1] })
                    .map_err(|e| format!("{e:?}"))?;
            }
            let odom = Odometry {
                x: o[0],
                y: o[1],
                theta: o[2],
                v: o[3],
                w: o[4],
            };
            let out = self
                .model
                .step(&mut self.scratch, ep, Features::F32(ranges), &odom)
                .map_err(|e| format!("{e:?}"))?;
            self.rows[k].push(Row {
                ranges: ranges.to_vec(),
                odometry: [o[0], o[1], o[2], o[3], o[4]],
                goal: g,
                action: out.action,
            });
            actions.push(out.action);
        }
        Ok(actions)
    }
}

/// `episodes` through the batch with the blob driving: the outcomes and each episode's rows.
fn drive(model: &Model<'_>, episodes: &[EpisodeRef]) -> (Vec<Outcome>, Vec<Vec<Row>>) {
    let sim = sim();
    let worlds = worlds(&sim);
    let req = model.requirements();
    let mut hidden = vec![vec![0f32; req.hidden_f32]; episodes.len()];
    let mut d = CoreDriver {
        model,
        scratch: vec![0f32; req.scratch_f32],
        episodes: hidden
            .iter_mut()
            .map(|h| Episode::new(model.config(), h).unwrap())
            .collect(),
        rows: vec![Vec::new(); episodes.len()],
    };
    let out = run_batch(&worlds, &sim, episodes, BEAMS, false, &mut d).unwrap();
    (out, d.rows)
}

#[test]
fn a_policy_through_the_batch_is_replayed_step_for_step_on_its_states() {
    let blob = test_support::lidar_blob();
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let (out, rows) = drive(&model, &refs(0..6));
    // All episodes' states in one sequence with resets, as eval_lidar.py hands them over.
    let all: Vec<(bool, &Row)> = rows
        .iter()
        .flat_map(|r| r.iter().enumerate().map(|(t, row)| (t == 0, row)))
        .collect();
    let num = model.config().num_actions;
    let steps = Steps {
        ranges: &all
            .iter()
            .flat_map(|(_, r)| r.ranges.clone())
            .collect::<Vec<_>>(),
        odometry: &all.iter().flat_map(|(_, r)| r.odometry).collect::<Vec<_>>(),
        goal: &all.iter().flat_map(|(_, r)| r.goal).collect::<Vec<_>>(),
        episode_start: &all.iter().map(|&(s, _)| s).collect::<Vec<_>>(),
        prev_action: &all
            .iter()
            .enumerate()
            .map(|(t, &(s, _))| if s { num } else { all[t - 1].1.action })
            .collect::<Vec<_>>(),
    };
    let replayed = replay(&model, &steps).unwrap();
    let taken: Vec<usize> = all.iter().map(|(_, r)| r.action).collect();
    assert_eq!(replayed, taken);
    // The outcome records the actions the policy returned, one reward each, and the rows
    // were the episode's own: its goal throughout, scans that change as the robot moves.
    for (o, r) in out.iter().zip(&rows) {
        assert_eq!(o.actions, r.iter().map(|x| x.action).collect::<Vec<_>>());
        assert_eq!(o.rewards.len(), r.len());
        assert_eq!(o.poses.len(), r.len());
        assert!(o.expert.is_empty());
        assert!(r.iter().all(|x| x.goal == r[0].goal));
        let res = o.result.as_ref().unwrap();
        assert_eq!(res.steps as usize, r.len());
    }
    assert!(rows
        .iter()
        .any(|r| r.windows(2).any(|w| w[0].ranges != w[1].ranges)));
    assert!(taken.len() >= 60, "{} steps", taken.len());
}

#[test]
fn an_episode_is_the_same_whatever_runs_beside_it() {
    let blob = test_support::lidar_blob();
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let (together, rows) = drive(&model, &refs(0..5));
    for k in [0u64, 3, 4] {
        let (alone, alone_rows) = drive(&model, &refs([k]));
        assert_eq!(alone[0].result, together[k as usize].result, "episode {k}");
        assert_eq!(alone[0].actions, together[k as usize].actions);
        assert_eq!(alone[0].rewards, together[k as usize].rewards);
        assert_eq!(alone_rows[0], rows[k as usize]);
    }
    // The expert's labels too: one expert answers for every slot.
    let sim = sim();
    let worlds = worlds(&sim);
    let mut follow = Follow;
    let many = run_batch(&worlds, &sim, &refs(0..4), BEAMS, true, &mut follow).unwrap();
    let one = run_batch(&worlds, &sim, &refs([2]), BEAMS, true, &mut follow).unwrap();
    assert_eq!(one[0].expert, many[2].expert);
    assert_eq!(one[0].result, many[2].result);
}

struct Follow;

impl Decide for Follow {
    type Error = String;
    fn decide(&mut self, b: &StepBatch<'_>) -> Result<Vec<usize>, String> {
        b.expert.map(<[usize]>::to_vec).ok_or("no expert".into())
    }
}

/// Full speed ahead for `steps` agent steps, then the stop action.
struct DashThenStop {
    steps: u32,
    taken: Vec<u32>,
}

impl Decide for DashThenStop {
    type Error = String;
    fn decide(&mut self, b: &StepBatch<'_>) -> Result<Vec<usize>, String> {
        let table = ActionTable::paper();
        let full = table.actions.iter().position(|&a| a == (0.7, 0.0)).unwrap();
        let stop = table.stop().unwrap();
        let slots = b.slots.iter().max().map_or(0, |&k| k + 1);
        self.taken.resize(self.taken.len().max(slots), 0);
        Ok(b.slots
            .iter()
            .map(|&k| {
                self.taken[k] += 1;
                if self.taken[k] > self.steps {
                    stop
                } else {
                    full
                }
            })
            .collect())
    }
}

#[test]
fn the_outcome_carries_the_rest_beside_the_stop_in_the_fields_the_trainer_reads() {
    let sim = sim();
    let worlds = worlds(&sim);
    let mut d = DashThenStop {
        steps: 3,
        taken: Vec::new(),
    };
    let out = run_batch(&worlds, &sim, &refs(0..4), BEAMS, false, &mut d).unwrap();
    // Every episode stopped at the fourth step, moving unless the supervisor held it: the
    // rest is then further along than the stop decision, by at most the full-speed
    // overshoot (0.194 m, sim/tests/rest.rs).
    let mut moved = 0;
    for o in &out {
        let r = o.result.as_ref().unwrap();
        assert!(r.stopped && r.steps == 4, "{r:?}");
        let gap = (r.rest_distance - r.final_distance).abs();
        assert!(gap < 0.2, "{r:?}");
        moved += usize::from(gap > 0.02);
    }
    assert!(moved > 0, "no episode stopped at speed");
    let json: serde_json::Value = serde_json::to_value(&out).unwrap();
    for o in json.as_array().unwrap() {
        for key in ["actions", "rewards", "expert", "poses"] {
            assert!(o[key].is_array(), "{key}");
        }
        let r = &o["result"];
        for key in ["success", "stopped", "success_at_rest"] {
            assert!(r[key].is_boolean(), "{key}");
        }
        for key in [
            "final_distance",
            "rest_distance",
            "spl",
            "sct",
            "geodesic",
            "path_length",
        ] {
            assert!(r[key].is_f64(), "{key}");
        }
        // train_lidar.py's means and eval_lidar.py's contact rate.
        for key in ["contacts", "steps"] {
            assert!(r[key].is_u64(), "{key}");
        }
    }
}

/// The expert's episodes (it drives to the goal and stops there) beside ones stopped short
/// (four steps in), on the default 300-step limit: the outcomes of both.
fn to_the_goal_and_short() -> (Vec<Outcome>, Vec<Outcome>) {
    let mut sim = SimConfig::default();
    sim.episode.max_steps = 300;
    let worlds = worlds(&sim);
    let expert = run_batch(&worlds, &sim, &refs(0..6), BEAMS, true, &mut Follow).unwrap();
    let mut d = DashThenStop {
        steps: 3,
        taken: Vec::new(),
    };
    let short = run_batch(&worlds, &sim, &refs(0..3), BEAMS, false, &mut d).unwrap();
    (expert, short)
}

#[test]
fn success_at_rest_is_the_stop_with_the_rest_inside_the_radius() {
    let (expert, short) = to_the_goal_and_short();
    let radius = SimConfig::default().episode.success_radius;
    let mut seen = [0usize; 2];
    for o in expert.iter().chain(&short) {
        let r = o.result.as_ref().unwrap();
        assert_eq!(
            r.success_at_rest,
            r.stopped && r.rest_distance <= radius,
            "{r:?}"
        );
        seen[usize::from(r.success_at_rest)] += 1;
    }
    assert!(seen[0] > 0 && seen[1] > 0, "true/false: {seen:?}");
    // The expert's stops reach the goal: at rest too, for most.
    let at_rest = expert
        .iter()
        .filter(|o| o.result.as_ref().unwrap().success_at_rest)
        .count();
    assert!(at_rest * 2 > expert.len(), "{at_rest} of {}", expert.len());
}

/// The success bonus is paid once, on the step that ends an episode in success, and nowhere
/// else: without it no step earns more than its progress (at most the 0.7 m/s for a third of
/// a second, 0.23 m, and what the wheels coast past it).
#[test]
fn the_success_bonus_is_paid_once_on_the_success_step() {
    let (expert, short) = to_the_goal_and_short();
    let bonus = sim_batch::batch::REWARD_SUCCESS as f32;
    let mut paid = 0;
    for o in expert.iter().chain(&short) {
        let r = o.result.as_ref().unwrap();
        let (last, before) = o.rewards.split_last().unwrap();
        assert!(
            before.iter().all(|x| x.abs() < 0.5),
            "{r:?} {:?}",
            o.rewards
        );
        if r.success {
            assert!((last - bonus).abs() < 0.5, "{r:?}: {last}");
            paid += 1;
        } else {
            assert!(last.abs() < 0.5, "{r:?}: {last}");
        }
    }
    assert!(paid > 0 && paid < expert.len() + short.len(), "{paid} paid");
}

struct Fixed(Result<Vec<usize>, String>);

impl Decide for Fixed {
    type Error = String;
    fn decide(&mut self, _: &StepBatch<'_>) -> Result<Vec<usize>, String> {
        self.0.clone()
    }
}

#[test]
fn a_bad_request_is_an_error() {
    let sim = sim();
    let worlds = worlds(&sim);
    let two = refs(0..2);
    let run = |episodes: &[EpisodeRef], beams, d: &mut Fixed| {
        run_batch(&worlds, &sim, episodes, beams, false, d).map(|_| ())
    };
    let ok = || Fixed(Ok(vec![0, 0]));
    assert!(matches!(
        run(&two, 7, &mut ok()),
        Err(BatchError::BeamCount { beams: 7, .. })
    ));
    assert!(matches!(
        run(&two, 0, &mut ok()),
        Err(BatchError::BeamCount { .. })
    ));
    let far = [EpisodeRef {
        world: 3,
        seed: 9,
        index: 0,
    }];
    assert!(matches!(
        run(&far, BEAMS, &mut ok()),
        Err(BatchError::NoWorld { world: 3 })
    ));
    assert!(matches!(
        run(&two, BEAMS, &mut Fixed(Ok(vec![0]))),
        Err(BatchError::ActionCount {
            expected: 2,
            got: 1
        })
    ));
    assert!(matches!(
        run(&two, BEAMS, &mut Fixed(Ok(vec![0, 28]))),
        Err(BatchError::BadAction {
            action: 28,
            actions: 28
        })
    ));
    // The policy's own error comes back as it was raised (the binding re-raises it).
    assert!(matches!(
        run(&two, BEAMS, &mut Fixed(Err("boom".into()))),
        Err(BatchError::Decide(e)) if e == "boom"
    ));
    // A stop from everyone ends the batch after one call.
    let stop = ActionTable::paper().stop().unwrap();
    assert!(run(&two, BEAMS, &mut Fixed(Ok(vec![stop, stop]))).is_ok());
}
