//! The sending half of the host end.

use std::vec::Vec;

use crate::encoder::{HostEncoder, MAX_FRAMED};
use crate::framing::DELIMITER;
use crate::identity::ModelId;
use crate::wire::{
    AnchoredGoal, BottleneckFrame, BottleneckPart, Downlink, Goal, Heartbeat, LidarSummary,
    Odometry, Scan, Stop, UpdateBegin, UpdateChunk, WireError, MAX_BOTTLENECK_BYTES,
    MAX_CHUNK_BYTES, MAX_PARTED_BYTES,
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
    /// Every packet starts with a delimiter too ([`Self::with_leading_delimiter`]).
    leading_delimiter: bool,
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
            leading_delimiter: false,
        }
    }

    /// A host end whose every packet also starts with the frame delimiter, for a line that can
    /// deliver noise (bursts, a receiver joining mid-stream). The controller ends a frame only
    /// at a zero, so noise with no zero in its tail runs into the next packet and takes it
    /// down too (its CRC fails): after every burst, one more packet is lost. A zero in front
    /// ends the noise as a garbage frame of its own, and the packet arrives. It costs one byte
    /// a packet; the receiver skips the empty frame two delimiters make, so a controller of
    /// any schema reads the same messages.
    pub fn with_leading_delimiter(mut self) -> Self {
        self.leading_delimiter = true;
        self
    }

    /// Tags every packet with the pre-shared `key` from now on (feature `auth-link`); send a
    /// Hello next, with a session newer than any before (a boot counter).
    #[cfg(feature = "auth-link")]
    pub fn set_link_key(&mut self, key: crate::auth::LinkKey) {
        self.encoder.set_link_key(key);
    }

    /// Binds every tag from now on to the controller's boot counter, as its
    /// [`crate::wire::Challenge`] announced it (tag v2); then send a Hello.
    #[cfg(feature = "auth-link")]
    pub fn set_link_boot(&mut self, boot: u32) {
        self.encoder.set_link_boot(boot);
    }

    /// The seq the next packet gets.
    pub fn next_seq(&self) -> u32 {
        self.encoder.next_seq()
    }

    /// Frames any downlink message with the next seq.
    pub fn send(&mut self, msg: &Downlink<'_>) -> Result<Vec<u8>, WireError> {
        let n = self.encoder.encode(msg, &mut self.buf)?;
        Ok(packet(
            self.leading_delimiter,
            self.buf.get(..n).unwrap_or(&[]),
        ))
    }

    /// Opens a session for the model `model_id` (`ModelId::of` its blob).
    pub fn hello(&mut self, session: u32, model_id: ModelId) -> Result<Vec<u8>, WireError> {
        let n = self.encoder.hello(session, model_id, &mut self.buf)?;
        Ok(packet(
            self.leading_delimiter,
            self.buf.get(..n).unwrap_or(&[]),
        ))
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

    /// Stops episode `episode` now (schema 7, `Downlink::Stop`): the controller's mode goes to
    /// `Stopped` and its wheels ramp down from its next poll. Resend it until `Status::mode`
    /// reports `Stopped` (a repeat changes nothing); a Goal with a newer id starts again.
    pub fn stop(&mut self, episode: u32) -> Result<Vec<u8>, WireError> {
        self.send(&Downlink::Stop(Stop { episode }))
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
        let lead = self.leading_delimiter;
        let r = self.encoder.feature_frame(
            frame,
            features,
            embed_dim,
            tokens_per_chunk,
            &mut buf,
            |p| out.push(packet(lead, p)),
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

    /// The projector's bottleneck computed on the host (PAP maps, LPR values): one
    /// `Bottleneck` packet, or, larger than one packet carries ([`MAX_BOTTLENECK_BYTES`]), as
    /// many [`Self::bottleneck_parts`] as it needs, without parity (the bytes concatenated).
    pub fn bottleneck(&mut self, frame: u32, values: &[f32]) -> Result<Vec<u8>, WireError> {
        let data: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        if data.len() > MAX_BOTTLENECK_BYTES && data.len() <= MAX_PARTED_BYTES {
            let k = data.len().div_ceil(MAX_BOTTLENECK_BYTES) as u8;
            return self
                .bottleneck_parts(frame, values, k, 0)
                .map(|p| p.concat());
        }
        self.send(&Downlink::Bottleneck(BottleneckFrame {
            frame,
            data: &data,
        }))
    }
}

impl LinkHost {
    /// Begins (or resumes, with the same metadata) a model update (schema 8): the signed
    /// metadata and its signature. See [`crate::host::UpdateSender`] for the whole exchange.
    pub fn update_begin(
        &mut self,
        metadata: &[u8],
        signature: &[u8],
    ) -> Result<Vec<u8>, WireError> {
        self.send(&Downlink::UpdateBegin(UpdateBegin {
            metadata,
            signature,
        }))
    }

    /// Bytes `offset..` of the update's stream (image then golden trace), at most
    /// [`crate::wire::MAX_UPDATE_CHUNK_BYTES`].
    pub fn update_chunk(&mut self, offset: u32, data: &[u8]) -> Result<Vec<u8>, WireError> {
        self.send(&Downlink::UpdateChunk(UpdateChunk { offset, data }))
    }

    /// Every chunk sent: the controller checks both hashes.
    pub fn update_finish(&mut self) -> Result<Vec<u8>, WireError> {
        self.send(&Downlink::UpdateFinish)
    }
}

impl LinkHost {
    /// A bottleneck in `data_parts` parts plus `parity_parts` Reed-Solomon parity parts
    /// ([`crate::fec`], schema 6): one framed packet per part, data parts first. Any
    /// `data_parts` of them that arrive give the controller the bottleneck bit for bit.
    pub fn bottleneck_parts(
        &mut self,
        frame: u32,
        values: &[f32],
        data_parts: u8,
        parity_parts: u8,
    ) -> Result<Vec<Vec<u8>>, WireError> {
        let len = values.len() * 4;
        let (k, m) = (usize::from(data_parts), usize::from(parity_parts));
        let part = BottleneckPart::part_len(len, k);
        let mut buf = std::vec![0u8; (k + m) * part];
        for (dst, v) in buf.chunks_exact_mut(4).zip(values) {
            dst.copy_from_slice(&v.to_le_bytes());
        }
        let field = "part.parts";
        crate::fec::encode(k, m, part, &mut buf).map_err(|_| WireError::BadField { field })?;
        let len = u16::try_from(len).map_err(|_| WireError::BadField { field: "part.len" })?;
        buf.chunks(part.max(1))
            .enumerate()
            .map(|(index, data)| {
                self.send(&Downlink::BottleneckPart(BottleneckPart {
                    frame,
                    index: index as u8,
                    data_parts,
                    parity_parts,
                    len,
                    data,
                }))
            })
            .collect()
    }
}

/// The framed packet `framed`, behind a delimiter if `lead`.
fn packet(lead: bool, framed: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(framed.len() + usize::from(lead));
    if lead {
        out.push(DELIMITER);
    }
    out.extend_from_slice(framed);
    out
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

    /// Every message the controller's framing and packet check read from `bytes`, and the
    /// framing errors on the way.
    fn read(bytes: &[u8]) -> (Vec<Vec<u8>>, usize) {
        use crate::framing::{Accumulator, Fed};
        use crate::wire::MAX_FRAME;
        let mut acc = Accumulator::<MAX_FRAME>::new();
        let (mut messages, mut errors, mut at) = (Vec::new(), 0, 0);
        while at < bytes.len() {
            let (n, fed) = acc.feed(&bytes[at..]);
            at += n;
            match fed {
                Fed::Frame => match Packet::new_checked(acc.frame().unwrap()) {
                    Ok(p) => messages.push(p.message().to_vec()),
                    Err(_) => errors += 1,
                },
                Fed::Error(_) => errors += 1,
                Fed::Pending => {}
            }
        }
        (messages, errors)
    }

    #[test]
    fn a_leading_delimiter_is_the_same_packet_one_zero_later() {
        let (mut plain, mut led) = (LinkHost::new(), LinkHost::new().with_leading_delimiter());
        let odom = [1.0, 2.0, 0.5, 0.3, -0.1];
        let a = plain.odometry(odom).unwrap();
        let b = led.odometry(odom).unwrap();
        assert_eq!(b[0], DELIMITER);
        assert_eq!(&b[1..], &a[..]);
        let features = std::vec![7u8; 2 * 64 * 100];
        let a = plain.feature_packets(3, &features, 64, 48).unwrap();
        let b = led.feature_packets(3, &features, 64, 48).unwrap();
        assert_eq!((a.len(), b.len()), (3, 3));
        for (a, b) in a.iter().zip(&b) {
            assert_eq!((b[0], &b[1..]), (DELIMITER, &a[..]));
        }
    }

    #[test]
    fn noise_before_a_packet_takes_it_down_unless_a_delimiter_leads_it() {
        // What a burst leaves on the line: bytes with no zero in their tail.
        let noise: Vec<u8> = (0..57u32).map(|i| (i * 37 % 255 + 1) as u8).collect();
        let odom = [1.0, 2.0, 0.5, 0.3, -0.1];
        for lead in [false, true] {
            let mut host = LinkHost::new();
            if lead {
                host = host.with_leading_delimiter();
            }
            let first = host.odometry(odom).unwrap();
            let second = host.heartbeat(1234).unwrap();
            let line = [&first[..], &noise, &second].concat();
            let (messages, errors) = read(&line);
            // The packet before the noise always arrives; the one after only behind a zero.
            let expected = if lead { 2 } else { 1 };
            assert_eq!((messages.len(), errors), (expected, 1), "lead {lead}");
            let (clean, _) = read(&[&first[..], &second].concat());
            assert_eq!(messages[..], clean[..expected], "lead {lead}");
        }
    }
}
