//! Shared test rig: a small random model, a unicycle robot, and a driver that lends the
//! scratch per frame as firmware would. The host end is the crate's own `host::LinkHost`.
#![allow(dead_code)]

use firmware_bridge::control::Poll;
use firmware_bridge::wire::{LidarSummary, Odometry, LIDAR_NO_RETURN, LIDAR_SECTORS};
use firmware_bridge::{Controller, Instant, Workspace};
use half::f16;
use policy_core::{Activation, AlignedBuf, Config, Projector};
use test_support::Init;

#[allow(unused_imports)]
pub use firmware_bridge::ModelId;
pub use test_support::Rng;

pub fn small_config(projector: Projector) -> Config {
    Config {
        projector,
        tokens: 16,
        embed_dim: 32,
        visual_dim: 32,
        odom_dim: 8,
        num_actions: 28,
        action_embed_dim: 8,
        goal_dim: 8,
        hidden_size: 32,
        num_layers: 2,
        activation: Activation::Relu,
        has_value_head: true,
        reset_radius: 2.0,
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
            let p = ctl.poll(&mut ws, &wire[cursor..], Instant::from_millis(now));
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
