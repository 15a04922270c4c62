//! Shared test rig: a small random model, a unicycle robot, and a driver that lends the
//! scratch per frame as firmware would. The host end is the crate's own `host::LinkHost`.
#![allow(dead_code)]

use firmware_bridge::control::Poll;
use firmware_bridge::wire::{LidarSummary, Odometry, LIDAR_NO_RETURN, LIDAR_SECTORS};
use firmware_bridge::{Controller, Instant, Workspace};
use half::f16;
use policy_core::blob::{expected_tensors, write, Dtype, TensorData, TensorId};
use policy_core::{Activation, Config, Projector};

/// splitmix64: deterministic and good enough for weights and fault dice.
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    pub fn symmetric(&mut self, scale: f32) -> f32 {
        (self.unit() * 2.0 - 1.0) * scale
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }
    pub fn chance(&mut self, p: f32) -> bool {
        self.unit() < p
    }
}

pub const V_LEVELS: [f32; 4] = [0.0, 0.2, 0.4, 0.7];
pub const W_LEVELS: [f32; 7] = [-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0];
/// Index of the (0, 0) action in the table below.
pub const STOP_ACTION: usize = 3;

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

/// A random blob for `config`, in u32 storage so the base is 4-aligned as the reader needs.
/// `stop_bias` is added to the stop action's logit (negative: the policy rarely stops).
pub fn random_blob(config: &Config, seed: u64, stop_bias: f32) -> Vec<u32> {
    let mut rng = Rng(seed);
    let list = expected_tensors(config);
    let mut tensors = Vec::new();
    for spec in list.as_slice() {
        let n = spec.rows * spec.cols;
        let scale = 1.0 / (spec.cols as f32).sqrt();
        let data = if spec.id == TensorId::ACTIONS {
            let mut values = Vec::with_capacity(n);
            for v in V_LEVELS {
                for w in W_LEVELS {
                    values.extend([v, w]);
                }
            }
            TensorData::F32 {
                rows: spec.rows,
                cols: spec.cols,
                values,
            }
        } else {
            match spec.dtype {
                Dtype::F16 => TensorData::F16 {
                    rows: spec.rows,
                    cols: spec.cols,
                    values: (0..n)
                        .map(|_| f16::from_f32(rng.symmetric(2.0 * scale)))
                        .collect(),
                },
                Dtype::F32 => {
                    let mut values: Vec<f32> = (0..n).map(|_| rng.symmetric(0.5)).collect();
                    if spec.id == TensorId::POLICY_BIAS {
                        values[STOP_ACTION] += stop_bias;
                    }
                    TensorData::F32 {
                        rows: spec.rows,
                        cols: spec.cols,
                        values,
                    }
                }
            }
        };
        tensors.push((spec.id, data));
    }
    let bytes = write(config, &tensors).expect("blob");
    let mut words = vec![0u32; bytes.len().div_ceil(4)];
    bytemuck::cast_slice_mut::<u32, u8>(&mut words)[..bytes.len()].copy_from_slice(&bytes);
    words
}

pub fn bytes_of(words: &[u32]) -> &[u8] {
    bytemuck::cast_slice(words)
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
