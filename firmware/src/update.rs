//! Model updates over the link (issue 26; wire schema 8): the board's two model slots and
//! trusted record in its large memory (board.rs, firmware/README.md), `update::Agent` taking
//! the messages the controller hands out, and the swap at a step boundary.
//!
//! - Boot ([`boot`]): the newest valid record names the image to run; none (QEMU's RAM starts
//!   zeroed) provisions one from the loader's image in slot 0, after its detached signature
//!   verified as at every signed boot, with security counter 0. A pending image is reverted
//!   and the boot counted (`update::boot`), and the active slot must hold the recorded
//!   image's SHA-256, else the firmware stops: never a half-installed model.
//! - The rounds take each update message and answer it ([`Updates::handle`]); the slot being
//!   written is never the active one ([`BoardStorage`] refuses).
//! - A verified image is confirmed only when no episode runs, the wheels are at zero and no
//!   step is out ([`Updates::confirm`]): the golden trace runs there, in the rounds' scratch
//!   and the spare buffer set, the rounds waiting for it (the wheels stand). On a switch, the
//!   new model gets a controller and step job over the spare set, and the set the old ones
//!   held becomes the spare (ping-pong, so nothing the running controller holds is touched).
//!
//! Without `signed-blobs` there is no key to check a bundle against: every update message is
//! answered `Unsupported`.

use firmware_bridge::wire::{UpdateRefusal, UpdateReport};
use firmware_bridge::UpdateMsg;

#[cfg(feature = "signed-blobs")]
pub use signed::*;

/// What a firmware without updates answers.
#[cfg(not(feature = "signed-blobs"))]
pub struct Updates;

#[cfg(not(feature = "signed-blobs"))]
impl Updates {
    pub fn handle(&mut self, _msg: UpdateMsg<'_>) -> UpdateReport {
        UpdateReport::refused(UpdateRefusal::Unsupported, 0, 0)
    }
}

#[cfg(feature = "signed-blobs")]
mod signed {
    use core::mem::MaybeUninit;

    use cortex_m_semihosting::hprintln;
    use firmware_bridge::slots::record::{self, Image, Record, Stored};
    use firmware_bridge::slots::{Region, Storage, StorageError};
    use firmware_bridge::update::{self, Agent, Refusal, TraceBuffers, TraceFailure};
    use firmware_bridge::{Controller, ModelId, StepJob, SupervisorConfig};
    use policy_core::Model;

    use super::{UpdateMsg, UpdateRefusal, UpdateReport};
    use crate::blob_source::{self, Source};
    use crate::board;
    use crate::transport::Transport;

    /// The board's slots and record copies in RAM (QEMU's "mps.ram" or DDR). Writing RAM
    /// needs no erase, so erasing a slot is free (nothing reads a slot past what was
    /// written and hashed); a record copy is filled with 0xFF as flash would be.
    pub struct BoardStorage {
        /// The slot the running model lives in: never written.
        active: u8,
    }

    fn region(r: Region) -> Option<(usize, usize)> {
        match r {
            Region::Slot(s) => board::MODEL_SLOTS.get(usize::from(s)).copied(),
            Region::Record(c) => board::RECORD_COPIES
                .get(usize::from(c))
                .map(|&a| (a, board::RECORD_BYTES)),
        }
    }

    /// `len` bytes of `r` from `offset`, as an address, if they lie inside it.
    fn span(r: Region, offset: usize, len: usize) -> Result<usize, StorageError> {
        let (base, size) = region(r).ok_or(StorageError::OutOfBounds)?;
        let end = offset.checked_add(len).ok_or(StorageError::OutOfBounds)?;
        if end > size {
            return Err(StorageError::OutOfBounds);
        }
        Ok(base + offset)
    }

    impl Storage for BoardStorage {
        fn capacity(&self, r: Region) -> usize {
            region(r).map_or(0, |(_, n)| n)
        }

        fn read(&self, r: Region, offset: usize, out: &mut [u8]) -> Result<(), StorageError> {
            let at = span(r, offset, out.len())?;
            // SAFETY: `at..at + out.len()` lies inside one of the board's slot or record
            // regions (span), RAM in its memory map that nothing else in the firmware uses
            // (board.rs, memory.x); reading it has no side effects, and `out` is the caller's
            // own buffer, so the two cannot overlap.
            let src = unsafe { core::slice::from_raw_parts(at as *const u8, out.len()) };
            out.copy_from_slice(src);
            Ok(())
        }

        fn write(&mut self, r: Region, offset: usize, data: &[u8]) -> Result<(), StorageError> {
            if r == Region::Slot(self.active) {
                return Err(StorageError::Device);
            }
            let at = span(r, offset, data.len())?;
            // SAFETY: the bytes lie inside a slot or record region (span), RAM nothing else
            // uses; not the active slot (checked above), the only one a model borrows. A
            // slice from `mapped` borrows `self`, so none is alive across this `&mut self`.
            unsafe { core::ptr::copy_nonoverlapping(data.as_ptr(), at as *mut u8, data.len()) };
            Ok(())
        }

        fn erase(&mut self, r: Region) -> Result<(), StorageError> {
            match r {
                Region::Slot(s) if s == self.active => Err(StorageError::Device),
                Region::Slot(_) => span(r, 0, 0).map(|_| ()),
                Region::Record(_) => {
                    let at = span(r, 0, board::RECORD_BYTES)?;
                    // SAFETY: a whole record region (span), RAM nothing else uses and no
                    // model borrows; no slice of it outlives a call (`read` copies out).
                    unsafe { core::ptr::write_bytes(at as *mut u8, 0xFF, board::RECORD_BYTES) };
                    Ok(())
                }
            }
        }

        fn mapped(&self, slot: u8) -> Option<&[u8]> {
            let (base, len) = region(Region::Slot(slot))?;
            // SAFETY: a whole slot region, RAM nothing else uses; writes go through
            // `&mut self`, so none happens while this borrow of `self` lives.
            Some(unsafe { core::slice::from_raw_parts(base as *const u8, len) })
        }
    }

    /// The image `image` names, as the 'static view a model borrows.
    fn static_view(image: &Image) -> Option<&'static [u8]> {
        let (base, len) = region(Region::Slot(image.slot))?;
        let n = image.len as usize;
        if n > len {
            return None;
        }
        // SAFETY: inside the slot region; the slot is the active one, which BoardStorage
        // never writes while it is active, and it stops being active only at a swap, after
        // which nothing uses the model over it (its controller and job are dropped there).
        Some(unsafe { core::slice::from_raw_parts(base as *const u8, n) })
    }

    /// One set of the buffers a model's controller and step job hold: the controller's hidden
    /// state, the step's copy, the step's input.
    #[derive(Clone, Copy)]
    pub struct BufferSet {
        pub hidden: (*mut f32, usize),
        pub step_hidden: (*mut f32, usize),
        pub input: (*mut f32, usize),
    }

    /// `part` as a slice.
    ///
    /// # Safety
    /// `part` is a piece of the static arena, and no other reference to it is alive for as
    /// long as the slice is used.
    unsafe fn slice(part: (*mut f32, usize)) -> &'static mut [f32] {
        // SAFETY: the caller's promise.
        unsafe { core::slice::from_raw_parts_mut(part.0, part.1) }
    }

    /// The models of the slots, by slot: the one a swap builds lives here (the factory model
    /// lives in main's singleton).
    static mut MODELS: [MaybeUninit<Model<'static>>; 2] =
        [MaybeUninit::uninit(), MaybeUninit::uninit()];

    /// The update side of the rounds.
    pub struct Updates {
        agent: Agent,
        storage: BoardStorage,
        stored: Option<Stored>,
        public_key: [u8; 32],
        spare: Option<BufferSet>,
        supervisor: SupervisorConfig,
        /// A report to send once the link runs (a revert at boot).
        first: Option<UpdateReport>,
        /// Why updates are off, if they are.
        off: Option<&'static str>,
    }

    /// What a swap hands the rounds: the new step job, over the spare set (the new controller
    /// is written over the rounds' own, in place).
    pub struct Swap {
        pub job: StepJob<'static>,
        pub model: &'static Model<'static>,
        /// The set they hold (the spare until now).
        pub set: BufferSet,
    }

    /// At boot: the record, the image to run, and the update side. For a loader image only
    /// (the embedded blob is in flash, which this firmware does not write).
    pub fn boot(
        source: &Source,
        payload: &'static [u8],
        public_key: [u8; 32],
        link: &mut dyn Transport,
    ) -> (&'static [u8], Updates) {
        let off = |why| Updates {
            agent: Agent::new(),
            storage: BoardStorage { active: 0 },
            stored: None,
            public_key,
            spare: None,
            supervisor: SupervisorConfig::default(),
            first: None,
            off: Some(why),
        };
        let (blob, sig) = blob_source::signed(source, payload);
        let Source::External { .. } = source else {
            crate::signature::require(blob, sig, link);
            return (blob, off("the blob is embedded in flash"));
        };
        let in_slot0 = payload.len() <= board::MODEL_SLOTS[0].1;
        let mut storage = BoardStorage { active: 0 };
        if !in_slot0 || record::read(&storage).is_err() {
            // A first boot: the factory image, signed as every loader image is.
            crate::signature::require(blob, sig, link);
            if !in_slot0 {
                return (blob, off("the loader's image is larger than slot 0"));
            }
            let image = Image {
                slot: 0,
                len: blob.len() as u32,
                sha256: *ModelId::of(blob).as_bytes(),
            };
            // Only the record copies are written; slot 0 stays the active one.
            let provisioned = record::provision(&mut storage, Record::provisioned(image, 0));
            if provisioned.is_err() {
                return (blob, off("the record could not be written"));
            }
            hprintln!("update: record provisioned, slot 0, security counter 0");
        }
        let boot = match update::boot(&mut storage) {
            Ok(b) => b,
            Err(_) => crate::halt::fail("update: no record to boot from"),
        };
        let active = boot.active();
        storage.active = active.slot;
        if !update::holds(&storage, &active) {
            crate::halt::fail("update: the active slot does not hold the recorded image");
        }
        let Some(bytes) = static_view(&active) else {
            crate::halt::fail("update: the recorded image is larger than its slot")
        };
        hprintln!(
            "update: boot {}, slot {}, {} bytes, security counter {}{}",
            boot.boot_counter(),
            active.slot,
            active.len,
            boot.stored.record.installed_counter,
            if boot.reverted.is_some() {
                ", an unconfirmed image reverted"
            } else {
                ""
            }
        );
        let updates = Updates {
            agent: Agent::new(),
            storage,
            stored: Some(boot.stored),
            public_key,
            spare: None,
            supervisor: SupervisorConfig::default(),
            first: boot.reverted.as_ref().map(Agent::reverted),
            off: None,
        };
        (bytes, updates)
    }

    impl Updates {
        /// The set a new model starts in, and the supervisor its controller gets.
        pub fn set_spare(&mut self, spare: Option<BufferSet>, supervisor: SupervisorConfig) {
            if spare.is_none() && self.off.is_none() {
                self.off = Some("the arena has no room for a second buffer set");
            }
            if let Some(why) = self.off {
                hprintln!("update: off ({})", why);
            }
            self.spare = spare;
            self.supervisor = supervisor;
        }

        /// A report waiting since boot.
        pub fn take_first(&mut self) -> Option<UpdateReport> {
            self.first.take()
        }

        pub fn handle(&mut self, msg: UpdateMsg<'_>) -> UpdateReport {
            let Some(stored) = self.stored.as_mut().filter(|_| self.off.is_none()) else {
                return UpdateReport::refused(UpdateRefusal::Unsupported, 0, 0);
            };
            self.agent
                .handle(msg, &mut self.storage, stored, &self.public_key)
        }

        /// Whether a verified image waits for [`Self::confirm`].
        pub fn pending(&self) -> bool {
            self.agent.pending().is_some()
        }

        /// At a step boundary with no episode running: the golden trace in `scratch` and the
        /// spare set, the verdict recorded, its reports sent; on a switch, the new model's
        /// controller written over `ctl` and its job returned, both over the spare set, and
        /// `in_use` (the set the old controller and job held) becomes the spare.
        ///
        /// # Safety
        /// `in_use` is the set `ctl` and the running job hold, and the caller replaces that
        /// job with the returned one before anything else runs; `scratch` is the rounds'
        /// scratch, no workspace holding it.
        #[inline(never)]
        pub unsafe fn confirm(
            &mut self,
            scratch: &mut [f32],
            ctl: &mut Controller<'static, 'static, 'static>,
            in_use: BufferSet,
            mut send: impl FnMut(UpdateReport),
        ) -> Option<Swap> {
            let stored = self.stored.as_mut()?;
            let spare = self.spare?;
            let pending = *self.agent.pending()?;
            // The new model's buffers must fit the spare set and the scratches (both are the
            // running model's size): checked before the trace, so a confirmed model can
            // always be swapped in.
            let fits = self.storage.mapped(pending.image.slot).and_then(|s| {
                let model = Model::from_bytes(s.get(..pending.image.len as usize)?).ok()?;
                let req = model.requirements();
                Some(
                    req.scratch_f32 <= scratch.len()
                        && req.hidden_f32 <= spare.hidden.1.min(spare.step_hidden.1)
                        && StepJob::input_f32(&model) <= spare.input.1,
                )
            });
            if fits == Some(false) {
                let why = Refusal::Golden(TraceFailure::BuffersTooSmall);
                if let Some(r) = self.agent.drop_pending(&mut self.storage, stored, why) {
                    send(r);
                }
                return None;
            }
            let confirmation = {
                // SAFETY: the spare set is referenced by nothing (the caller's promise for
                // `in_use`, and the spare was the in-use set of controllers dropped at the
                // last swap); these borrows end with this block.
                let (hidden, input) = unsafe { (slice(spare.hidden), slice(spare.input)) };
                let buffers = TraceBuffers {
                    scratch,
                    hidden,
                    input,
                };
                self.agent.confirm(&mut self.storage, stored, buffers)?
            };
            for r in confirmation.reports() {
                send(r);
            }
            let image = confirmation.image?;
            let bytes = static_view(&image)?;
            let model = Model::from_bytes(bytes).ok()?;
            let slot = usize::from(image.slot);
            // SAFETY: MODELS[slot] is the new slot's cell; the running model is the other
            // slot's (updates go to the inactive slot) or main's, and the controller and job
            // that used this cell's last model were dropped at the swap after it.
            let model: &'static Model<'static> = unsafe {
                let cells = &mut *core::ptr::addr_of_mut!(MODELS);
                &*cells.get_mut(slot)?.write(model)
            };
            // SAFETY: the spare set, free since the trace's borrows ended above.
            let (hidden, step_hidden, input) = unsafe {
                (
                    slice(spare.hidden),
                    slice(spare.step_hidden),
                    slice(spare.input),
                )
            };
            // The record names the new image now: were the controller refused here (the fit
            // was checked above, so it is not), a reboot would start it.
            let h = model.requirements().hidden_f32;
            let hidden = hidden.get_mut(..h)?;
            let step_hidden = step_hidden.get_mut(..h)?;
            let input = input.get_mut(..StepJob::input_f32(model))?;
            let job = StepJob::new(model, step_hidden, input).ok()?;
            // Written over the running controller here rather than returned: a controller is
            // ~55 KB, and each by-value hand-over was another copy on PendSV's stack.
            *ctl = Controller::new(model, hidden, self.supervisor).ok()?;
            self.storage.active = image.slot;
            self.spare = Some(in_use);
            hprintln!(
                "update: slot {} confirmed and running ({} bytes), a fresh controller",
                image.slot,
                image.len
            );
            Some(Swap {
                job,
                model,
                set: spare,
            })
        }
    }
}
