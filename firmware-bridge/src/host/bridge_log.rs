//! Replaying a recorded downlink (the raw bytes the controller received) through the
//! controller's own receiver and chunk reassembly: the same framing, CRC, Hello (schema and
//! model) and sequence rules, the same in-order-exactly-once chunk rule, and policy-core's own
//! checks on every chunk. What comes out is the frames the controller would have stepped on,
//! had an episode been running: a log has no clock, so freshness and the episode are not
//! replayed.

use std::boxed::Box;
use std::vec::Vec;

use policy_core::{Features, Model, StepError};

use crate::identity::ModelId;
use crate::link::{LinkError, Received, Receiver};
use crate::parts::Parts;
use crate::reassembly::{DropReason, Reassembly, Verdict};
use crate::wire::{BottleneckFrame, BottleneckPart, Downlink, FeatureChunk, LinkCounters};

/// A frame that passed the link and policy-core's input checks.
#[derive(Clone, Debug, PartialEq)]
pub enum LoggedFrame {
    /// Reassembled features: P x E little-endian f16, token-major.
    Features { frame: u32, data: Vec<u8> },
    /// A bottleneck computed on the host, as sent.
    Bottleneck { frame: u32, values: Vec<f32> },
}

impl LoggedFrame {
    /// The frame id the host gave it.
    pub fn id(&self) -> u32 {
        match self {
            LoggedFrame::Features { frame, .. } | LoggedFrame::Bottleneck { frame, .. } => *frame,
        }
    }
}

/// A frame the controller would have dropped, and why.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DroppedFrame {
    pub frame: u32,
    pub reason: DropReason,
    /// What policy-core refused, when `reason` is [`DropReason::Refused`].
    pub refusal: Option<StepError>,
}

/// Everything a recorded downlink held, as the controller saw it.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct BridgeLog {
    /// Usable frames, in arrival order.
    pub frames: Vec<LoggedFrame>,
    pub dropped: Vec<DroppedFrame>,
    /// Every packet the receiver refused, in order (framing, CRC, parse, schema or model
    /// mismatch, before the Hello, stale or duplicate seq).
    pub refused: Vec<LinkError>,
    /// Accepted messages that are not frames (Hello, odometry, goals, lidar, heartbeats).
    pub other_messages: usize,
    /// The receiver's counters at the end of the log.
    pub counters: LinkCounters,
}

impl BridgeLog {
    /// Replays `bytes` as the controller running `model` would receive them.
    pub fn read(bytes: &[u8], model: &Model<'_>) -> BridgeLog {
        let mut replay = Replay {
            model,
            scratch: std::vec![0.0; model.requirements().scratch_f32],
            reassembly: Reassembly::new(),
            parts: Box::new(Parts::new()),
            partial: Partial::default(),
            log: BridgeLog::default(),
        };
        let mut rx = std::boxed::Box::new(Receiver::new(ModelId::of_model(model)));
        let mut rest = bytes;
        while !rest.is_empty() {
            let (used, received) = rx.poll(rest);
            rest = rest.get(used..).unwrap_or(&[]);
            match received {
                Received::Nothing => {}
                Received::Refused(e) => replay.log.refused.push(e),
                Received::Message { msg, .. } => replay.on_message(msg),
            }
        }
        if let Some(frame) = replay.reassembly.abort() {
            replay.drop(frame, DropReason::MissingChunk, None);
        }
        replay.log.counters = *rx.counters();
        replay.log
    }

    /// The first Hello refused for naming another schema or model: its frames were computed
    /// for something else.
    pub fn handshake_refusal(&self) -> Option<LinkError> {
        self.refused.iter().copied().find(|e| {
            matches!(
                e,
                LinkError::SchemaMismatch { .. } | LinkError::ModelMismatch { .. }
            )
        })
    }
}

/// The chunks of the frame in progress, kept whole so that policy-core can check them one by
/// one when the frame completes, exactly as the controller pushes them.
#[derive(Default)]
struct Partial {
    data: Vec<u8>,
    /// End of each chunk in `data`.
    chunk_ends: Vec<usize>,
}

struct Replay<'a, 'w> {
    model: &'a Model<'w>,
    scratch: Vec<f32>,
    reassembly: Reassembly,
    /// Boxed: its buffer is 24 KiB.
    parts: Box<Parts>,
    partial: Partial,
    log: BridgeLog,
}

impl Replay<'_, '_> {
    fn drop(&mut self, frame: u32, reason: DropReason, refusal: Option<StepError>) {
        self.log.dropped.push(DroppedFrame {
            frame,
            reason,
            refusal,
        });
    }

    fn on_message(&mut self, msg: Downlink<'_>) {
        match msg {
            Downlink::FeatureChunk(c) => self.on_chunk(&c),
            Downlink::Bottleneck(b) => self.on_bottleneck(&b),
            Downlink::BottleneckPart(p) => self.on_part(&p),
            _ => self.log.other_messages += 1,
        }
    }

    /// As `Controller`'s chunk handling: a chunk 0 abandons the frame in progress, then
    /// [`Reassembly`] decides.
    fn on_chunk(&mut self, c: &FeatureChunk<'_>) {
        if c.index == 0 {
            if let Some(old) = self.reassembly.abort() {
                self.drop(old, DropReason::MissingChunk, None);
            }
        }
        match self.reassembly.on_chunk(c) {
            Verdict::Orphan => {}
            Verdict::Drop { frame, reason } => self.drop(frame, reason, None),
            Verdict::Push { first, last } => {
                if first {
                    self.partial.data.clear();
                    self.partial.chunk_ends.clear();
                }
                self.partial.data.extend_from_slice(c.data);
                self.partial.chunk_ends.push(self.partial.data.len());
                if last {
                    self.complete(c.frame);
                }
            }
        }
    }

    fn complete(&mut self, frame: u32) {
        let data = std::mem::take(&mut self.partial.data);
        match self.check_features(&data) {
            Ok(()) => self.log.frames.push(LoggedFrame::Features { frame, data }),
            Err(e) => self.drop(frame, DropReason::Refused, Some(e)),
        }
    }

    /// policy-core's checks, chunk by chunk as the controller pushes them.
    fn check_features(&mut self, data: &[u8]) -> Result<(), StepError> {
        let mut frame = self.model.begin_frame(&mut self.scratch)?;
        let mut start = 0;
        for &end in &self.partial.chunk_ends {
            frame.push(Features::F16Le(data.get(start..end).unwrap_or(&[])))?;
            start = end;
        }
        frame.finish().map(|_| ())
    }

    /// As `Controller`'s bottleneck handling: it abandons a frame in progress; policy-core's
    /// `step_bottleneck` input checks decide.
    fn on_bottleneck(&mut self, b: &BottleneckFrame<'_>) {
        self.on_values(b.frame, b.data);
    }

    /// As `Controller`'s: [`Parts`] decides; a completed observation is a bottleneck.
    fn on_part(&mut self, p: &BottleneckPart<'_>) {
        let out = self.parts.on_part(p);
        if let Some((frame, reason)) = out.dropped {
            self.drop(frame, reason, None);
        }
        if let Some(done) = out.completed {
            let bytes = self.parts.bytes(done.len).to_vec();
            self.on_values(done.frame, &bytes);
        }
    }

    fn on_values(&mut self, frame: u32, data: &[u8]) {
        if let Some(old) = self.reassembly.abort() {
            self.drop(old, DropReason::MissingChunk, None);
        }
        let values: Vec<f32> = data
            .chunks_exact(4)
            .map(|x| f32::from_le_bytes([x[0], x[1], x[2], x[3]]))
            .collect();
        let expected = self.model.config().bottleneck();
        let refusal = if values.len() != expected {
            Some(StepError::WrongBottleneck {
                expected,
                got: values.len(),
            })
        } else if values.iter().any(|v| !v.is_finite()) {
            Some(StepError::NonFiniteInput {
                input: "bottleneck",
            })
        } else {
            None
        };
        match refusal {
            None => self
                .log
                .frames
                .push(LoggedFrame::Bottleneck { frame, values }),
            Some(e) => self.drop(frame, DropReason::Refused, Some(e)),
        }
    }
}
