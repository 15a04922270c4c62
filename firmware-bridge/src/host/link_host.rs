//! The sending half of the host end.

use std::vec::Vec;

use crate::encoder::{HostEncoder, MAX_FRAMED};
use crate::identity::ModelId;
use crate::wire::{
    AnchoredGoal, BottleneckFrame, Downlink, Goal, Heartbeat, LidarSummary, Odometry, Scan,
    WireError,
};

/// Numbers, encodes and frames the host's messages; each call returns the framed bytes of one
/// packet (or, for a feature frame, of all its chunks), ready to send.
pub struct LinkHost {
    encoder: HostEncoder,
    buf: Vec<u8>,
}

impl Default for LinkHost {
    fn default() -> Self {
        Self::new()
    }
}

impl LinkHost {
    pub fn new() -> Self {
        LinkHost {
            encoder: HostEncoder::new(),
            buf: std::vec![0; MAX_FRAMED],
        }
    }

    /// Tags every packet with the pre-shared `key` from now on (feature `auth-link`); send a
    /// Hello next, with a session newer than any before (a boot counter).
    #[cfg(feature = "auth-link")]
    pub fn set_link_key(&mut self, key: crate::auth::LinkKey) {
        self.encoder.set_link_key(key);
    }

    /// The seq the next packet gets.
    pub fn next_seq(&self) -> u32 {
        self.encoder.next_seq()
    }

    /// Frames any downlink message with the next seq.
    pub fn send(&mut self, msg: &Downlink<'_>) -> Result<Vec<u8>, WireError> {
        let n = self.encoder.encode(msg, &mut self.buf)?;
        Ok(self.buf.get(..n).unwrap_or(&[]).to_vec())
    }

    /// Opens a session for the model `model_id` (`ModelId::of` its blob).
    pub fn hello(&mut self, session: u32, model_id: ModelId) -> Result<Vec<u8>, WireError> {
        let n = self.encoder.hello(session, model_id, &mut self.buf)?;
        Ok(self.buf.get(..n).unwrap_or(&[]).to_vec())
    }

    /// Starts a new episode with this polar goal, relative to the current pose.
    pub fn goal(&mut self, r: f32, phi: f32) -> Result<Vec<u8>, WireError> {
        self.send(&Downlink::Goal(Goal { r, phi }))
    }

    /// Starts a new episode with this polar goal, relative to `start` in the odometry frame:
    /// the episode's odometry is then absolute, re-anchored by the controller.
    pub fn anchored_goal(
        &mut self,
        r: f32,
        phi: f32,
        start: policy_core::Pose,
    ) -> Result<Vec<u8>, WireError> {
        self.send(&Downlink::AnchoredGoal(AnchoredGoal {
            r,
            phi,
            start_x: start.x,
            start_y: start.y,
            start_theta: start.theta,
        }))
    }

    /// Odometry relative to the episode start (after [`Self::goal`]) or absolute (after
    /// [`Self::anchored_goal`]): a wire [`Odometry`], or `[x, y, theta, v, w]` as a trace
    /// stores it.
    pub fn odometry(&mut self, odom: impl Into<Odometry>) -> Result<Vec<u8>, WireError> {
        self.send(&Downlink::Odometry(odom.into()))
    }

    pub fn heartbeat(&mut self, host_time_ms: u32) -> Result<Vec<u8>, WireError> {
        self.send(&Downlink::Heartbeat(Heartbeat { host_time_ms }))
    }

    pub fn lidar(&mut self, scan: LidarSummary) -> Result<Vec<u8>, WireError> {
        self.send(&Downlink::Lidar(scan))
    }

    /// One frame of extracted features (P x E little-endian f16, token-major) as chunks of
    /// `tokens_per_chunk` tokens of `embed_dim` values: one framed packet per chunk.
    pub fn feature_packets(
        &mut self,
        frame: u32,
        features: &[u8],
        embed_dim: usize,
        tokens_per_chunk: usize,
    ) -> Result<Vec<Vec<u8>>, WireError> {
        let mut out = Vec::new();
        let mut buf = std::mem::take(&mut self.buf);
        let r = self.encoder.feature_frame(
            frame,
            features,
            embed_dim,
            tokens_per_chunk,
            &mut buf,
            |p| out.push(p.to_vec()),
        );
        self.buf = buf;
        r.map(|()| out)
    }

    /// [`Self::feature_packets`], concatenated.
    pub fn features(
        &mut self,
        frame: u32,
        features: &[u8],
        embed_dim: usize,
        tokens_per_chunk: usize,
    ) -> Result<Vec<u8>, WireError> {
        self.feature_packets(frame, features, embed_dim, tokens_per_chunk)
            .map(|p| p.concat())
    }

    /// A lidar agent's scan, ranges in millimetres (the agent's beam count, in beam order).
    pub fn scan(&mut self, frame: u32, ranges_mm: &[u16]) -> Result<Vec<u8>, WireError> {
        let data: Vec<u8> = ranges_mm.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.send(&Downlink::Scan(Scan {
            frame,
            ranges_mm: &data,
        }))
    }

    /// The projector's bottleneck computed on the host (PAP maps, LPR values).
    pub fn bottleneck(&mut self, frame: u32, values: &[f32]) -> Result<Vec<u8>, WireError> {
        let data: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.send(&Downlink::Bottleneck(BottleneckFrame {
            frame,
            data: &data,
        }))
    }
}
