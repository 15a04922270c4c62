//! Shared test rig: a small random model, a unicycle robot, and a driver that lends the
//! scratch per frame as firmware would. The host end is the crate's own `host::LinkHost`.
#![allow(dead_code)]

use firmware_bridge::control::Poll;
use firmware_bridge::wire::{Downlink, LidarSummary, Odometry, LIDAR_NO_RETURN, LIDAR_SECTORS};
use firmware_bridge::{Controller, Instant, SupervisorConfig, Workspace};
use half::f16;
use policy_core::{AlignedBuf, Config, Model, Projector};
use test_support::Init;

#[allow(unused_imports)]
pub use firmware_bridge::ModelId;
pub use test_support::Rng;

/// The small agent of test-support (16 tokens of 32) with `projector`.
pub fn small_config(projector: Projector) -> Config {
    test_support::small_agent(projector, 16, 32)
}

/// A small lidar agent: 36 beams through two circular convolutions.
pub fn lidar() -> Config {
    let conv = |channels, kernel, stride| policy_core::Conv1d {
        channels,
        kernel,
        stride,
    };
    Config {
        tokens: 36,
        embed_dim: 1,
        ..small_config(Projector::Lidar {
            convs: policy_core::ConvStack::new(&[conv(4, 5, 2), conv(8, 3, 2)]).unwrap(),
        })
    }
}

pub fn cap() -> Config {
    small_config(Projector::CrossAttention {
        queries: 2,
        heads: 2,
    })
}

pub fn pap() -> Config {
    small_config(Projector::PureAttention {
        queries: 4,
        score: policy_core::AttentionScore::Dot,
    })
}

/// A random blob for `config`, aligned as the reader needs: f16 weights in ±2/sqrt(fan-in), f32
/// tensors in ±0.5. `stop_bias` is added to the stop action's logit (negative: the policy
/// rarely stops).
pub fn random_blob(config: &Config, seed: u64, stop_bias: f32) -> AlignedBuf {
    let init = Init {
        f16_gain: 2.0,
        f32_bound: Some(0.5),
        stop_bias,
    };
    AlignedBuf::from_bytes(&test_support::random_blob(config, seed, &init))
}

/// The buffers a controller (or policy-core stepped directly) over `model` borrows:
/// `(scratch, hidden)`, zeroed.
pub fn buffers(model: &Model<'_>) -> (Vec<f32>, Vec<f32>) {
    let req = model.requirements();
    (vec![0.0; req.scratch_f32], vec![0.0; req.hidden_f32])
}

/// A controller over `model` with the default supervisor, its hidden state in `hidden`.
pub fn controller<'m, 'w, 'h>(
    model: &'m Model<'w>,
    hidden: &'h mut [f32],
) -> Controller<'m, 'w, 'h> {
    Controller::new(model, hidden, SupervisorConfig::default()).unwrap()
}

/// Runs `test` on a controller (default supervisor) over the [`random_blob`] of `config`, with
/// the scratch it lends per frame and the model's id for the Hello.
pub fn with_controller<R>(
    config: &Config,
    seed: u64,
    stop_bias: f32,
    test: impl FnOnce(&mut Controller<'_, '_, '_>, &mut [f32], ModelId) -> R,
) -> R {
    let blob = random_blob(config, seed, stop_bias);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let (mut scratch, mut hidden) = buffers(&model);
    let mut ctl = controller(&model, &mut hidden);
    test(&mut ctl, &mut scratch, ModelId::of_model(&model))
}

/// One frame's features, P x E f16 little-endian.
pub fn random_features(rng: &mut Rng, config: &Config) -> Vec<u8> {
    (0..config.tokens * config.embed_dim)
        .flat_map(|_| f16::from_f32(rng.symmetric(1.0)).to_le_bytes())
        .collect()
}

pub fn clear_scan() -> LidarSummary {
    LidarSummary {
        ranges_mm: [LIDAR_NO_RETURN; LIDAR_SECTORS],
    }
}

/// A unicycle integrating the commands it is given; its odometry is what the host reports.
#[derive(Clone, Copy, Debug, Default)]
pub struct Robot {
    pub odom: Odometry,
}

impl Robot {
    pub fn drive(&mut self, v: f32, w: f32, dt: f32) {
        let o = &mut self.odom;
        o.x += v * o.theta.cos() * dt;
        o.y += v * o.theta.sin() * dt;
        o.theta += w * dt;
        o.v = v;
        o.w = w;
    }
}

/// What a scenario sees and does at each control tick.
pub trait Scenario {
    /// Bytes that arrive on the wire at `now_ms` (before this tick's polls).
    fn arrive(&mut self, now_ms: u64, wire: &mut Vec<u8>);
    /// Every poll's result (several per tick when one input holds several steps).
    fn observe(&mut self, now_ms: u64, poll: &Poll);
}

/// Runs `scenario` for `duration_ms` at `tick_ms`, lending the scratch per frame as firmware
/// does: the workspace lives across ticks until the frame in it completes or is dropped.
pub fn run(
    ctl: &mut Controller<'_, '_, '_>,
    scratch: &mut [f32],
    scenario: &mut impl Scenario,
    tick_ms: u64,
    duration_ms: u64,
) {
    let mut wire: Vec<u8> = Vec::new();
    let mut cursor = 0;
    let mut now = 0u64;
    scenario.arrive(now, &mut wire);
    loop {
        let mut ws = Workspace::new(scratch);
        while !ws.is_spent() {
            let p = ctl.poll_and_decide(&mut ws, &wire[cursor..], Instant::from_millis(now));
            cursor += p.consumed;
            scenario.observe(now, &p);
            if cursor == wire.len() {
                wire.clear();
                cursor = 0;
                now += tick_ms;
                if now > duration_ms {
                    return;
                }
                scenario.arrive(now, &mut wire);
            }
        }
    }
}

/// Another model's id: `id` with one bit flipped.
pub fn other(id: firmware_bridge::ModelId) -> firmware_bridge::ModelId {
    let mut bytes = id.0;
    bytes[0] ^= 1;
    firmware_bridge::ModelId(bytes)
}

/// Whatever parses as a downlink body is its canonical encoding: emit writes the same bytes
/// (a panic otherwise, which proptest reports with the input, shrunk).
pub fn downlink_reemits_itself(bytes: &[u8]) {
    if let Ok(msg) = Downlink::parse(bytes) {
        let mut out = vec![0u8; 2 * bytes.len() + 64];
        let n = msg.emit(&mut out).unwrap();
        assert_eq!(&out[..n], bytes, "{msg:?} re-emits other bytes");
    }
}

/// The unframed packet (seq, message, tag if any, CRC) of one framed packet as the host
/// sends it (COBS, delimiter last).
pub fn unframe(framed: &[u8]) -> Vec<u8> {
    let mut buf = framed[..framed.len() - 1].to_vec();
    let n = firmware_bridge::framing::decode_in_place(&mut buf).unwrap();
    buf.truncate(n);
    buf
}

/// Frames `packet` again with its CRC recomputed: a mutation that passes the frame check.
pub fn reseal(packet: &[u8]) -> Vec<u8> {
    let mut p = packet.to_vec();
    let n = p.len() - firmware_bridge::crc::CRC_LEN;
    let crc = firmware_bridge::crc::crc32(&p[..n]);
    p[n..].copy_from_slice(&crc.to_le_bytes());
    let mut out = vec![0u8; firmware_bridge::framing::max_encoded_len(p.len()) + 1];
    let m = firmware_bridge::framing::encode(&p, &mut out).unwrap();
    out.truncate(m);
    out
}
