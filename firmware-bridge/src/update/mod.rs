//! Installing a new model while the old one drives (issue 26; feature `signed-blobs`): the
//! signed metadata first, then the image and its golden trace streamed in offset-addressed
//! chunks into the inactive slot, hashed as they arrive, then the golden trace run on the new
//! model, and only then the switch, by one record write.
//!
//! The order of the checks, each of which leaves the active model running:
//! 1. [`Updater::begin`]: the metadata's Ed25519 signature (the `signed-blobs` key), its
//!    security counter against the installed one (lower: refused, whatever the signature),
//!    its sizes against the slot. Only then is the inactive slot erased.
//! 2. [`Updater::chunk`]: a chunk must start where the last one ended ([`Updater::next_offset`],
//!    what the controller reports, so a host whose session was lost resumes there). SHA-256
//!    runs over the stream, so a 34 MB image is never read twice.
//! 3. [`Updater::finish`]: every byte arrived and both hashes are the signed ones; the record
//!    becomes `Pending` (the active image still runs; a reboot now reverts it).
//! 4. [`confirm`]: the golden trace on the new slot, in its own episode and buffers; the
//!    record switches to the new image and its counter only if every action agrees and every
//!    logit is within the trace's tolerance, else it drops the pending image. The caller then
//!    swaps at a step boundary: a new `Controller` over the new model (hidden state zero, no
//!    episode, the link closed until a Hello names the new model's id).
//!
//! A power cut at any byte of any of this leaves the old model or the new confirmed one
//! (slots/record.rs), and [`boot`] reverts a pending image and counts the boot.

pub mod agent;
pub mod golden;

use ed25519_dalek::{Signature, VerifyingKey};
use policy_core::Model;
use sha2::{Digest, Sha256};

use crate::identity::ModelId;
use crate::slots::record::{self, Image, Record, Stored, UpdateState};
use crate::slots::{other, Region, Storage, StorageError};
use crate::wire::{UpdateRefusal, UpdateReport};
pub use agent::{Agent, Confirmation};
pub use golden::{Trace, TraceFailure};

/// What the metadata's signature signs first (version 1 of the update scheme), so that it is
/// valid as nothing else signed with the blob key.
pub const UPDATE_CONTEXT: &[u8; 19] = b"navpolicy update v1";
/// Bytes of the metadata (the wire's `UpdateBegin` carries exactly these).
pub const METADATA_LEN: usize = crate::wire::UPDATE_METADATA_LEN;
/// Bytes of the message the signature signs.
pub const SIGNED_LEN: usize = UPDATE_CONTEXT.len() + METADATA_LEN;

/// The signed metadata of an update.
///
/// ```text
/// image sha256 [32] | image len u32 | security counter u32 | trace sha256 [32] | trace len u32
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Metadata {
    pub image_sha256: [u8; 32],
    pub image_len: u32,
    pub security_counter: u32,
    pub trace_sha256: [u8; 32],
    pub trace_len: u32,
}

impl Metadata {
    pub fn encode(&self) -> [u8; METADATA_LEN] {
        let mut b = [0u8; METADATA_LEN];
        b[..32].copy_from_slice(&self.image_sha256);
        b[32..36].copy_from_slice(&self.image_len.to_le_bytes());
        b[36..40].copy_from_slice(&self.security_counter.to_le_bytes());
        b[40..72].copy_from_slice(&self.trace_sha256);
        b[72..76].copy_from_slice(&self.trace_len.to_le_bytes());
        b
    }

    pub fn decode(b: &[u8]) -> Option<Self> {
        let b: &[u8; METADATA_LEN] = b.try_into().ok()?;
        let mut image_sha256 = [0u8; 32];
        let mut trace_sha256 = [0u8; 32];
        image_sha256.copy_from_slice(&b[..32]);
        trace_sha256.copy_from_slice(&b[40..72]);
        let word = |at: usize| u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]]);
        Some(Metadata {
            image_sha256,
            image_len: word(32),
            security_counter: word(36),
            trace_sha256,
            trace_len: word(72),
        })
    }

    /// The message the signature signs: [`UPDATE_CONTEXT`] then the encoded metadata.
    pub fn signed_message(&self) -> [u8; SIGNED_LEN] {
        let mut m = [0u8; SIGNED_LEN];
        m[..UPDATE_CONTEXT.len()].copy_from_slice(UPDATE_CONTEXT);
        m[UPDATE_CONTEXT.len()..].copy_from_slice(&self.encode());
        m
    }

    /// Image and trace, the bytes streamed into the slot.
    pub fn total_len(&self) -> u64 {
        u64::from(self.image_len) + u64::from(self.trace_len)
    }
}

/// Why an update step was refused. In every case the active model keeps driving.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Refusal {
    /// The metadata is not [`METADATA_LEN`] bytes, or its image is empty.
    BadMetadata,
    /// The signature is not 64 bytes, the key not an Ed25519 key, or it does not verify
    /// (another key, a byte of the metadata changed).
    BadSignature,
    /// A valid signature over a security counter below the installed one (a rollback).
    Rollback { counter: u32, installed: u32 },
    /// Image and trace do not fit in a slot.
    TooLarge { len: u64, capacity: u64 },
    /// A chunk or `finish` without a `begin`.
    NotStarted,
    /// A chunk not at the offset the controller wants (`expected`): resend from there.
    WrongOffset { expected: u32 },
    /// A chunk past the end of image and trace.
    Overrun,
    /// `finish` before every byte arrived.
    Incomplete { next: u32 },
    /// The streamed image's SHA-256 is not the signed one (a byte changed on the way).
    ImageHash,
    /// The streamed trace's SHA-256 is not the signed one.
    TraceHash,
    /// The new image is not a blob policy-core loads (`wire::blob_error_code`'s code).
    BadModel { code: u8 },
    /// The slot is not mapped, so the model cannot be run in place.
    NotMapped,
    /// The golden trace did not pass on the new model.
    Golden(TraceFailure),
    /// A storage operation failed (on a simulated board: the power was cut).
    Storage(StorageError),
    /// An image is pending its golden trace: [`confirm`] it (or reboot, which drops it)
    /// before another update may overwrite its slot.
    Pending,
}

impl Refusal {
    /// The wire's code and a detail, for the uplink and logs.
    pub fn code(&self) -> (u8, u32) {
        let (code, detail) = self.wire();
        (code.code(), detail)
    }

    /// The wire's refusal and its detail.
    pub fn wire(&self) -> (UpdateRefusal, u32) {
        use UpdateRefusal as W;
        let step = |s: u16| u32::from(s);
        match *self {
            Refusal::BadMetadata => (W::BadMetadata, 0),
            Refusal::BadSignature => (W::BadSignature, 0),
            Refusal::Rollback { counter, .. } => (W::Rollback, counter),
            Refusal::TooLarge { len, .. } => (W::TooLarge, u32::try_from(len).unwrap_or(u32::MAX)),
            Refusal::NotStarted => (W::NotStarted, 0),
            Refusal::WrongOffset { expected } => (W::WrongOffset, expected),
            Refusal::Overrun => (W::Overrun, 0),
            Refusal::Incomplete { next } => (W::Incomplete, next),
            Refusal::ImageHash => (W::ImageHash, 0),
            Refusal::TraceHash => (W::TraceHash, 0),
            Refusal::BadModel { code } => (W::BadModel, u32::from(code)),
            Refusal::NotMapped => (W::NotMapped, 0),
            Refusal::Golden(TraceFailure::Malformed) => (W::TraceMalformed, 0),
            Refusal::Golden(TraceFailure::WrongShape) => (W::TraceWrongShape, 0),
            Refusal::Golden(TraceFailure::BuffersTooSmall) => (W::TraceBuffersTooSmall, 0),
            Refusal::Golden(TraceFailure::StepRefused { step: s, .. }) => {
                (W::TraceStepRefused, step(s))
            }
            Refusal::Golden(TraceFailure::ActionDiffers { step: s, .. }) => {
                (W::TraceActionDiffers, step(s))
            }
            Refusal::Golden(TraceFailure::LogitOutside { step: s, .. }) => {
                (W::TraceLogitOutside, step(s))
            }
            Refusal::Storage(_) => (W::Storage, 0),
            Refusal::Pending => (W::Pending, 0),
        }
    }

    /// The uplink's report of this refusal; `next` is the offset wanted (0 if none).
    pub fn report(&self, next: u32) -> UpdateReport {
        let (code, detail) = self.wire();
        UpdateReport::refused(code, next, detail)
    }
}

impl From<StorageError> for Refusal {
    fn from(e: StorageError) -> Self {
        Refusal::Storage(e)
    }
}

/// Whether `signature` signs `meta` for `public_key` (`verify_strict`, as signed blobs).
pub fn verify_metadata(meta: &Metadata, signature: &[u8], public_key: &[u8; 32]) -> bool {
    let Ok(signature) = <&[u8; 64]>::try_from(signature) else {
        return false;
    };
    let Ok(key) = VerifyingKey::from_bytes(public_key) else {
        return false;
    };
    key.verify_strict(&meta.signed_message(), &Signature::from_bytes(signature))
        .is_ok()
}

/// An update being received.
#[derive(Clone)]
struct Receiving {
    meta: Metadata,
    slot: u8,
    next: u32,
    image: Sha256,
    trace: Sha256,
}

/// An image written, hashed and recorded as pending, waiting for its golden trace.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pending {
    pub image: Image,
    pub counter: u32,
    pub trace_len: u32,
}

/// The receiving side of an update: a few words and two SHA-256 states, no buffer (chunks
/// go straight to the slot).
#[derive(Default)]
pub struct Updater {
    receiving: Option<Receiving>,
}

impl Updater {
    pub const fn new() -> Self {
        Updater { receiving: None }
    }

    /// The offset the controller wants next, if an update is being received.
    pub fn next_offset(&self) -> Option<u32> {
        self.receiving.as_ref().map(|r| r.next)
    }

    /// The metadata of the update being received.
    pub fn metadata(&self) -> Option<&Metadata> {
        self.receiving.as_ref().map(|r| &r.meta)
    }

    /// Drops the update being received (the slot keeps whatever was written; it is not
    /// active and the next `begin` erases it).
    pub fn abort(&mut self) {
        self.receiving = None;
    }

    /// Starts (or, for the same metadata, resumes) an update; returns the offset wanted.
    /// Nothing is written before the signature and the counter pass.
    pub fn begin(
        &mut self,
        storage: &mut impl Storage,
        stored: &Stored,
        metadata: &[u8],
        signature: &[u8],
        public_key: &[u8; 32],
    ) -> Result<u32, Refusal> {
        let meta = Metadata::decode(metadata).ok_or(Refusal::BadMetadata)?;
        if matches!(stored.record.state, UpdateState::Pending { .. }) {
            return Err(Refusal::Pending);
        }
        if !verify_metadata(&meta, signature, public_key) {
            return Err(Refusal::BadSignature);
        }
        if let Some(r) = self.receiving.as_ref().filter(|r| r.meta == meta) {
            // A host that lost its session sends the same bundle again: resume.
            return Ok(r.next);
        }
        let installed = stored.record.installed_counter;
        if meta.security_counter < installed {
            return Err(Refusal::Rollback {
                counter: meta.security_counter,
                installed,
            });
        }
        if meta.image_len == 0 {
            return Err(Refusal::BadMetadata);
        }
        let slot = other(stored.record.active.slot);
        let capacity = storage.capacity(Region::Slot(slot)) as u64;
        // The stream's offsets are u32: a bundle past 4 GiB cannot be addressed.
        if meta.total_len() > capacity || meta.total_len() > u64::from(u32::MAX) {
            return Err(Refusal::TooLarge {
                len: meta.total_len(),
                capacity,
            });
        }
        self.receiving = None;
        storage.erase(Region::Slot(slot))?;
        self.receiving = Some(Receiving {
            meta,
            slot,
            next: 0,
            image: Sha256::new(),
            trace: Sha256::new(),
        });
        Ok(0)
    }

    /// Writes the chunk at `offset` into the slot; returns the offset wanted next. A chunk
    /// at another offset changes nothing (the answer says where to resume).
    pub fn chunk(
        &mut self,
        storage: &mut impl Storage,
        offset: u32,
        data: &[u8],
    ) -> Result<u32, Refusal> {
        let r = self.receiving.as_mut().ok_or(Refusal::NotStarted)?;
        if offset != r.next {
            return Err(Refusal::WrongOffset { expected: r.next });
        }
        let len = u32::try_from(data.len()).map_err(|_| Refusal::Overrun)?;
        let end = offset.checked_add(len).ok_or(Refusal::Overrun)?;
        if u64::from(end) > r.meta.total_len() {
            return Err(Refusal::Overrun);
        }
        storage.write(Region::Slot(r.slot), offset as usize, data)?;
        // Split the chunk where the image ends and the trace begins.
        let in_image = r.meta.image_len.saturating_sub(offset).min(len) as usize;
        let (image, trace) = data.split_at(in_image.min(data.len()));
        r.image.update(image);
        r.trace.update(trace);
        r.next = end;
        Ok(end)
    }

    /// Checks that every byte arrived and both hashes are the signed ones, then records the
    /// image as pending. The active image still runs.
    pub fn finish(
        &mut self,
        storage: &mut impl Storage,
        stored: &mut Stored,
    ) -> Result<Pending, Refusal> {
        let r = self.receiving.take().ok_or(Refusal::NotStarted)?;
        if u64::from(r.next) != r.meta.total_len() {
            let next = r.next;
            self.receiving = Some(r);
            return Err(Refusal::Incomplete { next });
        }
        if <[u8; 32]>::from(r.image.finalize()) != r.meta.image_sha256 {
            return Err(Refusal::ImageHash);
        }
        if <[u8; 32]>::from(r.trace.finalize()) != r.meta.trace_sha256 {
            return Err(Refusal::TraceHash);
        }
        let pending = Pending {
            image: Image {
                slot: r.slot,
                len: r.meta.image_len,
                sha256: r.meta.image_sha256,
            },
            counter: r.meta.security_counter,
            trace_len: r.meta.trace_len,
        };
        let next = Record {
            state: UpdateState::Pending {
                image: pending.image,
                counter: pending.counter,
            },
            ..stored.record
        };
        *stored = record::commit(storage, stored, next)?;
        Ok(pending)
    }
}

/// Buffers the golden trace runs in: the new model's scratch and hidden state and one step's
/// input, none of them the running controller's.
pub struct TraceBuffers<'b> {
    pub scratch: &'b mut [f32],
    pub hidden: &'b mut [f32],
    pub input: &'b mut [f32],
}

/// Runs `pending`'s golden trace on its slot, then records the outcome: the new image active
/// with its counter installed, or (on any refusal) the pending image dropped. Returns the
/// image that runs from the next step boundary on.
pub fn confirm(
    storage: &mut impl Storage,
    stored: &mut Stored,
    pending: &Pending,
    buffers: TraceBuffers<'_>,
) -> Result<Image, Refusal> {
    let verdict = run_trace(storage, pending, buffers);
    settle(storage, stored, pending, verdict)
}

/// Records a golden trace's `verdict` on `pending` (what [`confirm`] does after [`run_trace`]):
/// the new image active with its counter, or the pending image dropped.
pub fn settle(
    storage: &mut impl Storage,
    stored: &mut Stored,
    pending: &Pending,
    verdict: Result<(), Refusal>,
) -> Result<Image, Refusal> {
    let next = match verdict {
        Ok(()) => Record {
            installed_counter: pending.counter,
            active: pending.image,
            state: UpdateState::Confirmed,
            ..stored.record
        },
        Err(_) => Record {
            state: UpdateState::Confirmed,
            ..stored.record
        },
    };
    *stored = record::commit(storage, stored, next)?;
    verdict.map(|()| pending.image)
}

/// Runs `pending`'s golden trace on its slot, changing nothing; [`settle`] records the verdict.
pub fn run_trace(
    storage: &impl Storage,
    pending: &Pending,
    buffers: TraceBuffers<'_>,
) -> Result<(), Refusal> {
    let slot = storage
        .mapped(pending.image.slot)
        .ok_or(Refusal::NotMapped)?;
    let len = pending.image.len as usize;
    let blob = slot.get(..len).ok_or(Refusal::NotMapped)?;
    let trace_end = len.saturating_add(pending.trace_len as usize);
    let trace = slot
        .get(len..trace_end)
        .ok_or(Refusal::Golden(TraceFailure::Malformed))?;
    let model = Model::from_bytes(blob).map_err(|e| Refusal::BadModel {
        code: crate::wire::blob_error_code(&e).0,
    })?;
    Trace::parse(trace)
        .and_then(|t| t.check(&model, buffers.scratch, buffers.hidden, buffers.input))
        .map_err(Refusal::Golden)
}

/// What a boot found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Boot {
    /// The record as written by this boot.
    pub stored: Stored,
    /// A pending image that was never confirmed and is now dropped.
    pub reverted: Option<Image>,
}

impl Boot {
    /// The image to run.
    pub fn active(&self) -> Image {
        self.stored.record.active
    }

    /// This boot's number, written before it is returned: the controller's freshness.
    pub fn boot_counter(&self) -> u32 {
        self.stored.record.boot
    }
}

/// Why a boot found nothing it could run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BootError {
    Record(record::RecordError),
    /// The boot counter could not be written; the boot must not open an authenticated
    /// link under a number already used (on a simulated board: the power was cut again).
    Storage(StorageError),
}

/// At boot: the newest record, a pending image reverted (it was never confirmed), and the
/// boot counter incremented and written before anything else runs.
pub fn boot(storage: &mut impl Storage) -> Result<Boot, BootError> {
    let stored = record::read(storage).map_err(BootError::Record)?;
    let reverted = match stored.record.state {
        UpdateState::Pending { image, .. } => Some(image),
        UpdateState::Confirmed => None,
    };
    let next = Record {
        boot: stored.record.boot.wrapping_add(1),
        state: UpdateState::Confirmed,
        ..stored.record
    };
    let stored = record::commit(storage, &stored, next).map_err(BootError::Storage)?;
    Ok(Boot { stored, reverted })
}

/// Whether the mapped slot holds `image` (its SHA-256): what the firmware computes anyway
/// for the Hello's model id.
pub fn holds(storage: &impl Storage, image: &Image) -> bool {
    storage
        .mapped(image.slot)
        .and_then(|s| s.get(..image.len as usize))
        .is_some_and(|b| ModelId::of(b).as_bytes() == &image.sha256)
}
