//! Precision plans measured on traces (issue 11): `--precision auto` passes verify on the
//! fixtures and on the heavy-tailed SAP trace, int8 everywhere is refused with the tensors
//! named, verify's stage bisection names the stage whose tensor was narrowed, and a trace
//! whose recorded encoder inputs disagree with policy-core's fails at the first such step.

use std::path::{Path, PathBuf};

use checkpoint_import::fold::fold;
use checkpoint_import::model_config::ModelSpec;
use checkpoint_import::trainer_checkpoint::Checkpoint;
use policy_core::blob::{Dtype, TensorId};
use policy_core::{AlignedBuf, Model};
use quantize::auto_plan::{self, Outcome};
use quantize::{quantize_folded, Plan};
use trace_parity::stage_bisect::{bisect, Stage};
use trace_parity::trace::{Trace, TraceDims};
use trace_parity::verify::{self, Tolerances};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("weights")
}

/// The small committed fixtures (not the demo: CI runs auto on small models only) and the
/// heavy-tailed SAP trace.
fn small_fixtures() -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root().join("fixtures"))
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("trace.safetensors").exists() && !p.ends_with("demo"))
        .collect();
    dirs.sort();
    assert!(dirs.len() >= 10, "{dirs:?}");
    dirs.push(root().join("precision/sap_heavy_tail"));
    dirs
}

struct Fixture {
    name: String,
    spec: ModelSpec,
    folded: Vec<checkpoint_import::fold::Folded>,
    trace: Trace,
}

fn load(dir: &Path) -> Fixture {
    let spec = ModelSpec::load(&dir.join("config.json")).unwrap();
    let ckpt = Checkpoint::load(&dir.join("checkpoint.safetensors")).unwrap();
    let folded = fold(&spec, &ckpt).unwrap();
    let trace = Trace::load(&dir.join("trace.safetensors"), &TraceDims::of(&spec.config)).unwrap();
    Fixture {
        name: dir.file_name().unwrap().to_string_lossy().into_owned(),
        spec,
        folded,
        trace,
    }
}

fn verify_plan(f: &Fixture, plan: &Plan, t: Tolerances) -> verify::Report {
    let blob = quantize_folded(&f.spec, &f.folded, plan).unwrap().blob;
    let buf = AlignedBuf::from_bytes(&blob);
    let model = Model::from_bytes(buf.as_bytes()).unwrap();
    verify::run(&model, &f.trace, t).unwrap()
}

#[test]
fn auto_plans_pass_verify_and_are_smaller_than_f16() {
    for dir in small_fixtures() {
        let f = load(&dir);
        let outcome =
            auto_plan::choose(&f.spec, &f.folded, &f.trace, Tolerances::default()).unwrap();
        let Outcome::Plan(m) = outcome else {
            panic!("{}: auto refused: {:?}", f.name, outcome.json()["reason"]);
        };
        // The plan's own blob, checked again from scratch.
        let again = verify_plan(&f, &m.plan, Tolerances::default());
        assert!(again.passed(), "{}:\n{}", f.name, again.table());
        assert!(
            m.blob.len() < m.f16_bytes,
            "{}: auto {} bytes, f16 {}",
            f.name,
            m.blob.len(),
            m.f16_bytes
        );
        let int8: Vec<String> = m
            .rows
            .iter()
            .filter(|r| r.dtype.is_int8())
            .map(|r| format!("{} ({})", r.name, r.dtype))
            .collect();
        // int8q is tried first: a matrix the plan keeps in int8 (f32 activations) is one whose
        // int8q products fail verify with the rest of the plan.
        for r in m.rows.iter().filter(|r| r.dtype == Dtype::I8) {
            let as_int8q = verify_plan(&f, &m.plan.with(r.id, Dtype::I8Q), Tolerances::default());
            assert!(!as_int8q.passed(), "{}: {} passes as int8q", f.name, r.name);
        }
        println!(
            "{}: auto {} bytes, f16 {} bytes (saves {:.1}%), logits max abs {:.3e}; int8: {}",
            f.name,
            m.blob.len(),
            m.f16_bytes,
            100.0 * (1.0 - m.blob.len() as f64 / m.f16_bytes as f64),
            m.report.logits.max_abs,
            int8.join(" ")
        );
    }
}

/// The heavy-tailed trace: features with channels x50 and high-norm tokens (as generated), and
/// both f16 everywhere and f32 query/key measured (printed: the generator's initialisation
/// rescales SAP's scores, so on this trace f16 everywhere passes too).
#[test]
fn heavy_tailed_sap_trace_is_heavy_tailed_and_wide_scores_pass() {
    let f = load(&root().join("precision/sap_heavy_tail"));
    let peak = f
        .trace
        .features
        .chunks_exact(2)
        .map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32().abs())
        .fold(0f32, f32::max);
    assert!(peak > 500.0, "feature |x| max {peak}: not heavy-tailed");
    let f16 = verify_plan(&f, &Plan::f16(&f.spec.config), Tolerances::default());
    let wide_scores = Plan::safe(&f.spec.config);
    assert_eq!(
        wide_scores.dtype(TensorId::SAP_KEY_WEIGHT),
        Some(Dtype::F32)
    );
    let wide = verify_plan(&f, &wide_scores, Tolerances::default());
    println!(
        "sap_heavy_tail: features |x| max {peak}; f16 everywhere {} (hidden rel L2 {:.3e}, logits {:.3e}); query/key f32 {} ({:.3e}, {:.3e})",
        f16.passed(),
        f16.hidden_rel_l2_max.iter().map(|h| h.0).fold(0.0, f64::max),
        f16.logits.max_abs,
        wide.passed(),
        wide.hidden_rel_l2_max.iter().map(|h| h.0).fold(0.0, f64::max),
        wide.logits.max_abs
    );
    assert!(wide.passed(), "{}", wide.table());
}

#[test]
fn int8_everywhere_is_refused_with_the_tensors_to_widen() {
    let f = load(&root().join("fixtures/cap_k2"));
    let int8 = Plan::default_int8(&f.spec.config);
    let outcome =
        auto_plan::check_fixed(&f.spec, &f.folded, &f.trace, Tolerances::default(), &int8).unwrap();
    let Outcome::Refused(r) = outcome else {
        panic!("the int8 plan passes on cap_k2: this test expects it not to");
    };
    assert!(!r.tensors.is_empty(), "{}", r.reason);
    // Each named tensor is int8 in the plan; widening the named ones makes it pass.
    let mut widened = int8.clone();
    for named in &r.tensors {
        let row = r
            .rows
            .iter()
            .find(|row| named.starts_with(&format!("{} ", row.name)))
            .unwrap_or_else(|| panic!("{named} is not a weight matrix"));
        assert_eq!(int8.dtype(row.id), Some(Dtype::I8), "{named}");
        widened.set(row.id, Dtype::F16);
    }
    let report = verify_plan(&f, &widened, Tolerances::default());
    assert!(report.passed(), "{:?}\n{}", r.tensors, report.table());
}

/// The default int8q plan on the fixture where the int8 one fails: refused the same way, the
/// named tensors int8q in the plan, and widening them passes.
#[test]
fn int8q_everywhere_is_refused_with_the_tensors_to_widen() {
    let f = load(&root().join("fixtures/cap_k2"));
    let int8q = Plan::default_int8q(&f.spec.config);
    let outcome =
        auto_plan::check_fixed(&f.spec, &f.folded, &f.trace, Tolerances::default(), &int8q)
            .unwrap();
    let Outcome::Refused(r) = outcome else {
        panic!("the int8q plan passes on cap_k2: this test expects it not to");
    };
    assert!(!r.tensors.is_empty(), "{}", r.reason);
    let mut widened = int8q.clone();
    for named in &r.tensors {
        let row = r
            .rows
            .iter()
            .find(|row| named.starts_with(&format!("{} (int8q", row.name)))
            .unwrap_or_else(|| panic!("{named} is not an int8q weight matrix"));
        assert_eq!(int8q.dtype(row.id), Some(Dtype::I8Q), "{named}");
        widened.set(row.id, Dtype::F16);
    }
    let report = verify_plan(&f, &widened, Tolerances::default());
    assert!(report.passed(), "{:?}\n{}", r.tensors, report.table());
}

/// A blob with every matrix f32 except one narrowed to int8, against tight tolerances: the
/// bisection names that tensor's stage and the tensor.
#[test]
fn bisection_names_the_stage_of_the_narrowed_tensor() {
    let f = load(&root().join("fixtures/cap_k1_tanh"));
    let c = f.spec.config;
    let tight = Tolerances {
        logits_max_abs: 1e-4,
        hidden_rel_l2: 1e-4,
        ..Tolerances::default()
    };
    let wide = quantize_folded(&f.spec, &f.folded, &Plan::f32(&c))
        .unwrap()
        .blob;
    let wide_buf = AlignedBuf::from_bytes(&wide);
    let reference = Model::from_bytes(wide_buf.as_bytes()).unwrap();
    let cases = [
        (TensorId::OUT_WEIGHT, Stage::Projector, "proj.out_weight"),
        (TensorId::gru_w_hh(1), Stage::Gru(1), "gru.l1.w_hh"),
        (TensorId::gru_w_ih(0), Stage::Gru(0), "gru.l0.w_ih"),
        (TensorId::POLICY_WEIGHT, Stage::Heads, "policy.weight"),
    ];
    for (id, stage, name) in cases {
        let plan = Plan::f32(&c).with(id, Dtype::I8);
        let blob = quantize_folded(&f.spec, &f.folded, &plan).unwrap().blob;
        let buf = AlignedBuf::from_bytes(&blob);
        let model = Model::from_bytes(buf.as_bytes()).unwrap();
        assert!(
            !verify::run(&model, &f.trace, tight.clone())
                .unwrap()
                .passed(),
            "{name}"
        );
        let b = bisect(&model, &reference, &f.trace, &tight).unwrap();
        let first = b.first.map(|i| b.stages[i].stage);
        assert_eq!(first, Some(stage), "{name}:{}", b.table());
        assert_eq!(b.widen, vec![format!("{name} (int8)")], "{}", b.table());
        assert!(b.reference_passes);
        // Upstream stages are bit-identical to the f32 replay.
        for e in &b.stages[..b.first.unwrap()] {
            assert_eq!(e.measured, 0.0, "{name}: {:?}", e);
        }
    }
}

#[test]
fn zeroed_encoder_inputs_fail_at_the_first_step_that_differs() {
    let f = load(&root().join("fixtures/pap_k4_dot"));
    let plan = Plan::f16(&f.spec.config);
    let report = verify_plan(&f, &plan, Tolerances::default());
    let inputs = report
        .inputs
        .as_ref()
        .expect("the fixture records encoder inputs");
    assert_eq!(inputs.diverging_steps, 0, "{}", report.table());
    assert!(report.passed());

    for which in ["odom_input", "goal_input"] {
        let mut f = load(&root().join("fixtures/pap_k4_dot"));
        let first_nonzero = match which {
            "odom_input" => {
                let v = f.trace.odom_input.as_mut().unwrap();
                let at = v.iter().position(|x| x.iter().any(|&e| e != 0.0)).unwrap();
                v.iter_mut().for_each(|x| *x = [0.0; 5]);
                at
            }
            _ => {
                let v = f.trace.goal_input.as_mut().unwrap();
                let at = v.iter().position(|x| x.iter().any(|&e| e != 0.0)).unwrap();
                v.iter_mut().for_each(|x| *x = [0.0; 3]);
                at
            }
        };
        let report = verify_plan(&f, &plan, Tolerances::default());
        assert!(!report.passed(), "{which} zeroed still passes");
        let first = report.inputs.as_ref().unwrap().first.clone().unwrap();
        assert_eq!((first.step, first.input), (first_nonzero, which));
        assert!(report
            .table()
            .contains(&format!("first diverging step {first_nonzero}")));
    }
}

/// An agent no fixture is: a SAP config drawn from `seed` (tokens, width, query/key and value
/// widths, hidden size, activation), fan-in weights as a trainer initialises them, and
/// ViT-like heavy-tailed features (a few channels x`channel_gain`, a few patch tokens with a
/// x8 norm, as `trainer_ref/generate_heavy_tailed.py` makes them). Its trace is the model
/// with every weight matrix in f32, replayed on those features with sampled previous actions
/// (as PPO's rollouts record them): the trainer's numbers up to f32 rounding.
fn unseen_heavy_tailed_sap(seed: u64, channel_gain: f32) -> Fixture {
    use policy_core::blob::expected_tensors;
    use policy_core::{Activation, Config, Projector};
    let mut rng = test_support::Rng::new(seed);
    let pick = |rng: &mut test_support::Rng, from: &[usize]| from[rng.below(from.len())];
    let config = Config {
        projector: Projector::SelfAttention {
            qk_dim: pick(&mut rng, &[16, 24, 32]),
            value_dim: pick(&mut rng, &[2, 4]),
        },
        tokens: pick(&mut rng, &[24, 36, 40, 52]),
        embed_dim: pick(&mut rng, &[48, 64, 80]),
        activation: [Activation::Relu, Activation::Gelu][rng.below(2)],
        hidden_size: pick(&mut rng, &[32, 48]),
        ..test_support::small_agent(Projector::Pca { components: 1 }, 1, 1)
    };
    let actions = test_support::PAPER_ACTIONS.to_vec();
    let folded: Vec<checkpoint_import::fold::Folded> = expected_tensors(&config)
        .as_slice()
        .iter()
        .map(|s| {
            let bound = 1.0 / (s.cols.max(1) as f32).sqrt();
            let values = if s.id == TensorId::ACTIONS {
                actions.iter().flatten().map(|&v| f64::from(v)).collect()
            } else {
                (0..s.rows * s.cols)
                    .map(|_| f64::from(rng.symmetric(bound)))
                    .collect()
            };
            checkpoint_import::fold::Folded {
                id: s.id,
                rows: s.rows,
                cols: s.cols,
                values,
            }
        })
        .collect();
    let spec = ModelSpec { config, actions };
    let (p, e) = (config.tokens, config.embed_dim);
    let heavy_channels: Vec<usize> = (0..3).map(|_| rng.below(e)).collect();
    let heavy_tokens: Vec<usize> = (0..2).map(|_| rng.below(p)).collect();
    let (episodes, length) = (4, 50);
    let steps = episodes * length;
    let features = (0..steps * p * e)
        .map(|i| {
            let (token, channel) = ((i / e) % p, i % e);
            let mut x = 2.0 * rng.uniform();
            if heavy_channels.contains(&channel) {
                x *= channel_gain;
            }
            if heavy_tokens.contains(&token) {
                x *= 8.0;
            }
            x
        })
        .flat_map(|x| half::f16::from_f32(x).to_le_bytes())
        .collect();
    let mut trace = trace_parity::trace::Trace {
        steps,
        features,
        odometry: vec![[0.0; 5]; steps],
        episode_start: vec![false; steps],
        goal: vec![[0.0; 2]; steps],
        prev_action: vec![0; steps],
        reset: vec![false; steps],
        logits: Vec::new(),
        aux_goal: Vec::new(),
        value: None,
        hidden: Vec::new(),
        odom_input: None,
        goal_input: None,
    };
    for t in 0..steps {
        let k = t % length;
        trace.episode_start[t] = k == 0;
        trace.goal[t] = [4.0 + rng.unit(), 0.5 * rng.uniform()];
        // Driving towards the goal, so the reset within 2 m fires in every episode.
        trace.odometry[t] = [0.12 * k as f32, 0.0, 0.0, 0.4, 0.0];
        trace.prev_action[t] = if k == 0 {
            config.num_actions
        } else {
            rng.below(config.num_actions)
        };
    }
    let reference = quantize_folded(&spec, &folded, &Plan::f32(&config))
        .unwrap()
        .blob;
    let buf = AlignedBuf::from_bytes(&reference);
    let model = Model::from_bytes(buf.as_bytes()).unwrap();
    let rec = trace_parity::trace_replay::record(&model, &trace).unwrap();
    let mut outputs = Vec::new();
    trace_parity::trace_replay::replay(&model, &trace, |s| {
        outputs.push((s.out.aux_goal, s.out.value, s.out.reset))
    })
    .unwrap();
    trace.logits = rec.logits;
    trace.hidden = rec.hidden;
    trace.aux_goal = outputs.iter().map(|o| o.0).collect();
    trace.value = Some(outputs.iter().map(|o| o.1.unwrap()).collect());
    trace.reset = outputs.iter().map(|o| o.2).collect();
    Fixture {
        name: format!("unseen SAP seed {seed}"),
        spec,
        folded,
        trace,
    }
}

/// Issue 22, item 9: `quantize` without `--precision` (the safe plan) passes verify on SAP
/// agents none of the fixtures is, with ViT-like heavy-tailed features, where f16 everywhere
/// (the default before) fails on most of them, their SAP query/key scores moved by f16
/// rounding.
#[test]
fn the_default_plan_passes_unseen_heavy_tailed_sap_agents_where_f16_fails() {
    let worst = |r: &verify::Report| r.hidden_rel_l2_max.iter().map(|h| h.0).fold(0.0, f64::max);
    let mut f16_failures = Vec::new();
    for seed in 1..=6 {
        let f = unseen_heavy_tailed_sap(seed, 50.0);
        let c = f.spec.config;
        let safe = verify_plan(&f, &Plan::safe(&c), Tolerances::default());
        let f16 = verify_plan(&f, &Plan::f16(&c), Tolerances::default());
        println!(
            "{} ({:?}, P={}, E={}, H={}): safe plan {} (hidden rel L2 {:.3e}), f16 everywhere {} ({:.3e})",
            f.name,
            c.projector,
            c.tokens,
            c.embed_dim,
            c.hidden_size,
            if safe.passed() { "passes" } else { "fails" },
            worst(&safe),
            if f16.passed() { "passes" } else { "fails" },
            worst(&f16),
        );
        assert!(safe.passed(), "{}:\n{}", f.name, safe.table());
        if !f16.passed() {
            f16_failures.push(seed);
        }
    }
    assert!(
        f16_failures.len() >= 4,
        "f16 everywhere fails only on seeds {f16_failures:?}: the features are not heavy-tailed \
         enough to show what the safe plan is for"
    );
}
