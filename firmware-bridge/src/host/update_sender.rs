//! The host's side of a model update (schema 8): which packets to send next, given what the
//! controller last reported. It does no I/O and keeps no clock: the caller sends what
//! [`UpdateSender::packets`] returns, feeds every [`UpdateReport`] it reads back to
//! [`UpdateSender::on_report`], and on a silence it judges too long (a lost packet, a lost
//! session) calls [`UpdateSender::resend`], which begins again with the same metadata: the
//! controller answers with the offset it has, and the stream resumes there.

use std::vec::Vec;

use super::LinkHost;
use crate::wire::{UpdateRefusal, UpdateReport, UpdateStage, WireError, MAX_UPDATE_CHUNK_BYTES};

/// How an update ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UpdateOutcome {
    /// The golden trace passed and the record switched; the new image's security counter.
    Confirmed { counter: u32 },
    /// Refused; the old model keeps driving.
    Refused { reason: UpdateRefusal, detail: u32 },
}

/// A signed bundle's update, paced by the controller's reports.
pub struct UpdateSender<'b> {
    metadata: &'b [u8],
    signature: &'b [u8],
    /// The image, then its golden trace.
    payload: &'b [u8],
    chunk: usize,
    /// How many chunks may be in flight beyond the offset last reported.
    window: usize,
    begun: bool,
    /// The offset the controller last reported wanting, and the end of what was sent since.
    acked: u32,
    sent: u32,
    finish_sent: bool,
    last: Option<UpdateStage>,
    /// The offset the last `WrongOffset` rewound to.
    rewound_to: Option<u32>,
}

impl<'b> UpdateSender<'b> {
    pub fn new(metadata: &'b [u8], signature: &'b [u8], payload: &'b [u8]) -> Self {
        UpdateSender {
            metadata,
            signature,
            payload,
            chunk: MAX_UPDATE_CHUNK_BYTES,
            window: 1,
            begun: false,
            acked: 0,
            sent: 0,
            finish_sent: false,
            last: None,
            rewound_to: None,
        }
    }

    /// Chunks of `bytes` (1 to [`MAX_UPDATE_CHUNK_BYTES`]) instead of the largest.
    pub fn with_chunk(mut self, bytes: usize) -> Self {
        self.chunk = bytes.clamp(1, MAX_UPDATE_CHUNK_BYTES);
        self
    }

    /// Up to `chunks` chunks in flight before a report (1: one per report, lockstep).
    pub fn with_window(mut self, chunks: usize) -> Self {
        self.window = chunks.max(1);
        self
    }

    /// The offset the controller last reported wanting.
    pub fn acked(&self) -> u32 {
        self.acked
    }

    /// Bytes of the stream.
    pub fn total(&self) -> usize {
        self.payload.len()
    }

    /// The last stage reported.
    pub fn stage(&self) -> Option<UpdateStage> {
        self.last
    }

    /// The packets to send now: the begin, then chunks up to the window past the offset
    /// acknowledged, then the finish once every byte is acknowledged. Empty while waiting.
    pub fn packets(&mut self, host: &mut LinkHost) -> Result<Vec<Vec<u8>>, WireError> {
        let mut out = Vec::new();
        if !self.begun {
            self.begun = true;
            out.push(host.update_begin(self.metadata, self.signature)?);
            return Ok(out);
        }
        if self.last != Some(UpdateStage::Receiving) {
            return Ok(out);
        }
        let limit = (self.acked as usize)
            .saturating_add(self.window.saturating_mul(self.chunk))
            .min(self.payload.len());
        while (self.sent as usize) < limit {
            let at = self.sent as usize;
            let end = (at + self.chunk).min(self.payload.len());
            out.push(host.update_chunk(self.sent, self.payload.get(at..end).unwrap_or(&[]))?);
            self.sent = end as u32;
        }
        if self.acked as usize == self.payload.len() && !self.finish_sent {
            self.finish_sent = true;
            out.push(host.update_finish()?);
        }
        Ok(out)
    }

    /// Takes a report; returns the outcome once the update has one.
    pub fn on_report(&mut self, r: &UpdateReport) -> Option<UpdateOutcome> {
        let (stage, refusal) = r.decoded().ok()?;
        self.last = Some(stage);
        match (stage, refusal) {
            (UpdateStage::Receiving, _) => {
                // Chunks past `next` may still be in flight (the window): only a refused
                // chunk or a silence says one was lost.
                self.acked = r.next;
                self.sent = self.sent.max(r.next);
                None
            }
            (UpdateStage::Refused, Some(UpdateRefusal::WrongOffset)) => {
                // A chunk overtook a lost one: resend from the offset wanted (once per loss:
                // the in-flight chunks behind it are refused the same way).
                self.last = Some(UpdateStage::Receiving);
                if self.rewound_to != Some(r.next) || self.sent <= r.next {
                    self.rewound_to = Some(r.next);
                    self.sent = r.next;
                }
                self.acked = r.next;
                None
            }
            (UpdateStage::Refused, Some(reason)) => Some(UpdateOutcome::Refused {
                reason,
                detail: r.detail,
            }),
            (UpdateStage::Confirmed, _) => Some(UpdateOutcome::Confirmed { counter: r.detail }),
            _ => None,
        }
    }

    /// After a silence: begin again with the same metadata (the controller resumes at the
    /// offset it has, or, if it verified already, reports a pending image).
    /// Once the controller reported the image verified, it confirms at its next step
    /// boundary on its own: a begin then would only be refused as pending, so this waits.
    pub fn resend(&mut self) {
        if matches!(
            self.last,
            Some(UpdateStage::Verified | UpdateStage::TracePassed)
        ) {
            return;
        }
        self.begun = false;
        self.finish_sent = false;
        self.sent = self.acked;
        self.last = None;
        self.rewound_to = None;
    }
}
