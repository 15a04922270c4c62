//! The sending half of the host end.

use std::vec::Vec;

use crate::encoder::{HostEncoder, MAX_FRAMED};
use crate::identity::ModelId;
use crate::wire::{
    AnchoredGoal, BottleneckFrame, Downlink, Goal, Heartbeat, LidarSummary, Odometry, Scan,
    WireError, MAX_CHUNK_BYTES,
};

/// Numbers, encodes and frames the host's messages; each call returns the framed bytes of one
/// packet (or, for a feature frame, of each of its chunks), ready to send. It does no I/O:
/// whatever carries the bytes (a UART, a TCP socket to QEMU, the simulation's faulty wire)
/// gets them packet by packet, so a fault model can act on whole packets.
pub struct LinkHost {
    encoder: HostEncoder,
    buf: Vec<u8>,
    /// The seq the next odometry reading gets.
    odometry_seq: u32,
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
            odometry_seq: 1,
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

    /// Starts episode `episode` with this polar goal, relative to the current pose. Resend it
    /// (the same id) until `Status::episode` reports it: a repeat changes nothing.
    pub fn goal(&mut self, episode: u32, r: f32, phi: f32) -> Result<Vec<u8>, WireError> {
        self.send(&Downlink::Goal(Goal { episode, r, phi }))
    }

    /// Starts a new episode with this polar goal, relative to `start` in the odometry frame:
    /// the episode's odometry is then absolute, re-anchored by the controller.
    pub fn anchored_goal(
        &mut self,
        episode: u32,
        r: f32,
        phi: f32,
        start: policy_core::Pose,
    ) -> Result<Vec<u8>, WireError> {
        self.send(&Downlink::AnchoredGoal(AnchoredGoal {
            episode,
            r,
            phi,
            start_x: start.x,
            start_y: start.y,
            start_theta: start.theta,
        }))
    }

    /// Odometry relative to the episode start (after [`Self::goal`]) or absolute (after
    /// [`Self::anchored_goal`]): a wire [`Odometry`], or `[x, y, theta, v, w]` as a trace
    /// stores it. The host end numbers the readings (the `seq` given is replaced); see
    /// [`Self::last_odometry_seq`].
    pub fn odometry(&mut self, odom: impl Into<Odometry>) -> Result<Vec<u8>, WireError> {
        let odom = Odometry {
            seq: self.odometry_seq,
            ..odom.into()
        };
        let bytes = self.send(&Downlink::Odometry(odom))?;
        self.odometry_seq = self.odometry_seq.wrapping_add(1);
        Ok(bytes)
    }

    /// The seq of the last odometry reading framed (0 before any).
    pub fn last_odometry_seq(&self) -> u32 {
        self.odometry_seq.wrapping_sub(1)
    }

    pub fn heartbeat(&mut self, host_time_ms: u32) -> Result<Vec<u8>, WireError> {
        self.send(&Downlink::Heartbeat(Heartbeat { host_time_ms }))
    }

    pub fn lidar(&mut self, scan: LidarSummary) -> Result<Vec<u8>, WireError> {
        self.send(&Downlink::Lidar(scan))
    }

    /// The most tokens of `embed_dim` f16 values one feature chunk holds (at least 1): the
    /// fewest chunks, and packets, per frame.
    pub fn max_tokens_per_chunk(embed_dim: usize) -> usize {
        (MAX_CHUNK_BYTES / (2 * embed_dim.max(1))).max(1)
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::framing::decode_in_place;
    use crate::wire::Packet;

    /// The messages of framed packets, as the controller's receiver reads them.
    fn chunks_of(packets: &[Vec<u8>]) -> Vec<(u32, u16, u16, usize)> {
        packets
            .iter()
            .map(|framed| {
                let mut buf = framed[..framed.len() - 1].to_vec();
                let n = decode_in_place(&mut buf).unwrap();
                let p = Packet::new_checked(&buf[..n]).unwrap();
                match Downlink::parse(p.message()).unwrap() {
                    Downlink::FeatureChunk(c) => (c.frame, c.index, c.count, c.data.len()),
                    other => panic!("{other:?}"),
                }
            })
            .collect()
    }

    #[test]
    fn the_fullest_chunk_fits_and_one_more_token_would_not() {
        for embed in [1, 32, 64, 384, 768, 1000, 1024, 3072] {
            let t = LinkHost::max_tokens_per_chunk(embed);
            assert!(t * 2 * embed <= MAX_CHUNK_BYTES, "E = {embed}: {t} tokens");
            assert!(
                (t + 1) * 2 * embed > MAX_CHUNK_BYTES,
                "E = {embed}: {t} tokens"
            );
        }
        // Wider than a chunk holds: one token, which the encoder then refuses by name.
        assert_eq!(LinkHost::max_tokens_per_chunk(4096), 1);
        let err = LinkHost::new()
            .feature_packets(0, &std::vec![0; 2 * 4096], 4096, 1)
            .unwrap_err();
        assert!(matches!(
            err,
            WireError::PayloadTooLarge {
                field: "chunk.data",
                ..
            }
        ));
    }

    #[test]
    fn a_paper_frame_goes_as_64_full_chunks_in_order() {
        let features = std::vec![0u8; 2 * 256 * 768];
        let tokens = LinkHost::max_tokens_per_chunk(768);
        let packets = LinkHost::new()
            .feature_packets(9, &features, 768, tokens)
            .unwrap();
        let expected: Vec<_> = (0..64).map(|i| (9, i, 64, MAX_CHUNK_BYTES)).collect();
        assert_eq!(chunks_of(&packets), expected);
        // A frame that is not whole chunks ends in a short one.
        let packets = LinkHost::new()
            .feature_packets(1, &features[..2 * 10 * 768], 768, tokens)
            .unwrap();
        assert_eq!(
            chunks_of(&packets),
            [(1, 0, 3, 6144), (1, 1, 3, 6144), (1, 2, 3, 3072)]
        );
    }
}
