//! The two ends of the link against each other: firmware-bridge's host end frames a trainer
//! trace's features and odometry as a host would send them, firmware-bridge's `Controller`
//! receives the bytes and steps policy-core; on a clean link every step equals policy-core
//! called directly on the same inputs.

use std::path::Path;

use checkpoint_import::model_config::ModelSpec;
use checkpoint_import::trainer_checkpoint::Checkpoint;
use firmware_bridge::host::LinkHost;
use firmware_bridge::wire::{LidarSummary, LIDAR_NO_RETURN, LIDAR_SECTORS};
use firmware_bridge::{Controller, Instant, ModelId, SupervisorConfig, Workspace};
use policy_core::{AlignedBuf, Episode, Features, Model, Odometry, PolarGoal, StepOutput};
use quantize::quantize;
use trace_parity::trace::{Trace, TraceDims};

const TICK_MS: u64 = 10;
/// The controller decides every 333,333 us from the goal (firmware-bridge's decision clock);
/// frame `t` goes out at the first tick after decision `t + 1` falls due, so each one is
/// complete, fresh and stepped in the poll that receives it (the workspace it completed in
/// lives for that poll only here).
fn frame_due_ms(t: usize) -> u64 {
    (333_333 * (t as u64 + 1)).div_ceil(1000)
}

#[test]
fn trace_streamed_through_the_bridge_steps_like_policy_core() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../weights/fixtures/demo");
    let spec = ModelSpec::load(&dir.join("config.json")).unwrap();
    let blob = quantize(
        &spec,
        &Checkpoint::load(&dir.join("checkpoint.safetensors")).unwrap(),
    )
    .unwrap()
    .blob;
    let aligned = AlignedBuf::from_bytes(&blob);
    let model = Model::from_bytes(aligned.as_bytes()).unwrap();
    let c = *model.config();
    let trace = Trace::load(&dir.join("trace.safetensors"), &TraceDims::of(&c)).unwrap();
    let frame_bytes = 2 * c.tokens * c.embed_dim;
    // The first episode of the trace.
    let steps = (1..trace.steps)
        .find(|&t| trace.episode_start[t])
        .unwrap_or(trace.steps);
    let [r, phi] = trace.goal[0];

    let req = model.requirements();
    let mut scratch = vec![0f32; req.scratch_f32];
    let mut hidden = vec![0f32; req.hidden_f32];
    let mut ctl = Controller::new(&model, &mut hidden, SupervisorConfig::default()).unwrap();
    let mut host = LinkHost::new();
    let clear = LidarSummary {
        ranges_mm: [LIDAR_NO_RETURN; LIDAR_SECTORS],
    };

    let mut stepped: Vec<StepOutput> = Vec::new();
    let mut sent = 0usize;
    let mut now = 0u64;
    while sent < steps && now < frame_due_ms(steps + 2) {
        let mut wire = Vec::new();
        if now == 0 {
            wire.extend(host.hello(1, ModelId::of_model(&model)).unwrap());
            wire.extend(host.goal(1, r, phi).unwrap());
        }
        // Odometry of the step whose frame goes out next.
        let odom = trace.odometry[sent.min(steps - 1)];
        if now.is_multiple_of(20) {
            wire.extend(host.odometry(odom).unwrap());
        }
        if now.is_multiple_of(50) {
            wire.extend(host.lidar(clear).unwrap());
        }
        if now.is_multiple_of(200) {
            wire.extend(host.heartbeat(now as u32).unwrap());
        }
        if now >= frame_due_ms(sent) {
            wire.extend(host.odometry(odom).unwrap());
            let f = &trace.features[sent * frame_bytes..(sent + 1) * frame_bytes];
            wire.extend(host.features(sent as u32, f, c.embed_dim, 5).unwrap());
            sent += 1;
        }
        let mut cursor = 0;
        while cursor < wire.len() {
            let mut progress = false;
            let mut ws = Workspace::new(&mut scratch);
            while !ws.is_spent() && cursor < wire.len() {
                let p = ctl.poll_and_decide(&mut ws, &wire[cursor..], Instant::from_millis(now));
                cursor += p.consumed;
                progress |= p.consumed > 0 || p.stepped.is_some();
                stepped.extend(p.stepped);
                if p.consumed == 0 && p.stepped.is_none() {
                    break;
                }
            }
            assert!(progress, "the controller made no progress at {now} ms");
        }
        now += TICK_MS;
        if stepped.last().is_some_and(|s| s.velocity == (0.0, 0.0)) {
            break;
        }
    }
    assert!(
        stepped.len() >= 10,
        "the bridge stepped only {} frames; counters {:?}, status {:?}, fault {:?}",
        stepped.len(),
        ctl.counters(),
        ctl.status(),
        ctl.take_fault()
    );
    assert_eq!(ctl.counters().frames_dropped, 0);

    // policy-core directly, same features and odometry, its own previous actions.
    let mut scratch = vec![0f32; req.scratch_f32];
    let mut hidden = vec![0f32; req.hidden_f32];
    let mut episode = Episode::new(&c, &mut hidden).unwrap();
    episode.start(PolarGoal { r, phi }).unwrap();
    for (t, bridge) in stepped.iter().enumerate() {
        let [x, y, theta, v, w] = trace.odometry[t];
        let f = Features::F16Le(&trace.features[t * frame_bytes..(t + 1) * frame_bytes]);
        let direct = model
            .step(
                &mut scratch,
                &mut episode,
                f,
                &Odometry { x, y, theta, v, w },
            )
            .unwrap();
        assert_eq!(
            *bridge, direct,
            "step {t}: the bridge and policy-core differ"
        );
    }
}
