//! The update's side of the link (schema 8): takes the messages the controller hands out
//! ([`crate::Controller::take_update`]), drives the [`Updater`] over the board's storage, and
//! answers each with the [`UpdateReport`] to send up. The golden trace and the switch wait for
//! the caller's step boundary ([`Agent::confirm`]): no step in flight, so the new model can
//! start in a fresh controller (hidden state zero, no episode until a Goal).

use crate::control::UpdateMsg;
use crate::slots::record::{Image, Stored};
use crate::slots::Storage;
use crate::wire::{UpdateReport, UpdateStage};

use super::{run_trace, settle, Pending, TraceBuffers, Updater};

/// An update in progress on one board: the receiving [`Updater`] and the image verified and
/// waiting for its golden trace.
#[derive(Default)]
pub struct Agent {
    updater: Updater,
    pending: Option<Pending>,
}

/// What [`Agent::confirm`] did: one or two reports (the trace's verdict, then the switch),
/// and the image to run from this step boundary on if it switched.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Confirmation {
    pub trace: UpdateReport,
    pub switched: Option<UpdateReport>,
    pub image: Option<Image>,
}

impl Confirmation {
    /// The reports to send up, in order.
    pub fn reports(&self) -> impl Iterator<Item = UpdateReport> + '_ {
        core::iter::once(self.trace).chain(self.switched)
    }
}

impl Agent {
    pub const fn new() -> Self {
        Agent {
            updater: Updater::new(),
            pending: None,
        }
    }

    /// The image verified by a finish, waiting for [`Self::confirm`] at a step boundary.
    pub fn pending(&self) -> Option<&Pending> {
        self.pending.as_ref()
    }

    /// The offset wanted next, if an update is being received.
    pub fn next_offset(&self) -> Option<u32> {
        self.updater.next_offset()
    }

    /// Applies one update message; returns the report to send up. Every refusal leaves the
    /// active model as it was.
    pub fn handle(
        &mut self,
        msg: UpdateMsg<'_>,
        storage: &mut impl Storage,
        stored: &mut Stored,
        public_key: &[u8; 32],
    ) -> UpdateReport {
        let result = match msg {
            UpdateMsg::Begin {
                metadata,
                signature,
            } => self
                .updater
                .begin(storage, stored, metadata, signature, public_key)
                .map(|next| UpdateReport::new(UpdateStage::Receiving, next, 0)),
            UpdateMsg::Chunk { offset, data } => self
                .updater
                .chunk(storage, offset, data)
                .map(|next| UpdateReport::new(UpdateStage::Receiving, next, 0)),
            UpdateMsg::Finish => self.updater.finish(storage, stored).map(|p| {
                self.pending = Some(p);
                UpdateReport::new(UpdateStage::Verified, 0, p.counter)
            }),
        };
        result.unwrap_or_else(|r| r.report(self.updater.next_offset().unwrap_or(0)))
    }

    /// At a step boundary: runs the pending image's golden trace in `buffers` (none of the
    /// running controller's) and records the verdict. `None` if nothing is pending. On
    /// `image: Some`, the caller swaps to a new controller over that slot.
    pub fn confirm(
        &mut self,
        storage: &mut impl Storage,
        stored: &mut Stored,
        buffers: TraceBuffers<'_>,
    ) -> Option<Confirmation> {
        let pending = self.pending.take()?;
        let verdict = run_trace(storage, &pending, buffers);
        let trace = match verdict {
            Ok(()) => UpdateReport::new(UpdateStage::TracePassed, 0, 0),
            Err(r) => r.report(0),
        };
        let passed = verdict.is_ok();
        let settled = settle(storage, stored, &pending, verdict);
        let (switched, image) = match settled {
            Ok(image) => (
                Some(UpdateReport::new(
                    UpdateStage::Confirmed,
                    0,
                    pending.counter,
                )),
                Some(image),
            ),
            // The trace failed: its report says why. It passed but the record write
            // failed: the old model stays (a reboot finds it), and the report says so.
            Err(r) if passed => (Some(r.report(0)), None),
            Err(_) => (None, None),
        };
        Some(Confirmation {
            trace,
            switched,
            image,
        })
    }

    /// Drops the pending image without running its trace, for a reason the caller found (a
    /// model whose buffers the board cannot hold beside the running one): the record stays on
    /// the active image. Returns the report, `None` if nothing was pending.
    pub fn drop_pending(
        &mut self,
        storage: &mut impl Storage,
        stored: &mut Stored,
        why: super::Refusal,
    ) -> Option<UpdateReport> {
        let pending = self.pending.take()?;
        let settled = settle(storage, stored, &pending, Err(why));
        Some(settled.err().unwrap_or(why).report(0))
    }

    /// The report a boot that dropped an unconfirmed image sends up (`update::boot`).
    pub fn reverted(image: &Image) -> UpdateReport {
        UpdateReport::new(UpdateStage::Reverted, 0, image.len)
    }
}
