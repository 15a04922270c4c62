//! The update tests' rig: a simulated flash whose power can be cut at any byte, two random
//! models with their signed bundles (image, golden trace, metadata, signature), and a driver
//! that streams a bundle through `update::Updater` as a controller would.
#![allow(dead_code)]

use ed25519_dalek::{Signer, SigningKey};
use firmware_bridge::slots::record::{self, Image, Record, Stored};
use firmware_bridge::slots::{Region, Storage, StorageError};
use firmware_bridge::update::golden::{InputKind, TraceWriter};
use firmware_bridge::update::{self, Metadata, Pending, Refusal, TraceBuffers, Updater};
use policy_core::{AlignedBuf, Config, Episode, Model, Odometry, PolarGoal};
use sha2::{Digest, Sha256};

use crate::common::{random_blob, small_config, Rng};

pub const SLOT_BYTES: usize = 256 * 1024;
pub const RECORD_BYTES: usize = 128;
/// policy-core's blob alignment, and more.
const ALIGN: usize = 64;

/// A byte-programmable flash of two slots and two record copies. With a budget, the power
/// is cut after that many bytes of writes (an erase costs one): the write in progress is
/// torn there, and every operation after it fails, until [`SimFlash::power_on`].
pub struct SimFlash {
    slots: [Vec<u8>; 2],
    records: [Vec<u8>; 2],
    budget: Option<usize>,
    pub spent: usize,
    pub dead: bool,
}

impl SimFlash {
    pub fn new() -> Self {
        SimFlash {
            slots: [
                vec![0xFF; SLOT_BYTES + ALIGN],
                vec![0xFF; SLOT_BYTES + ALIGN],
            ],
            records: [vec![0xFF; RECORD_BYTES], vec![0xFF; RECORD_BYTES]],
            budget: None,
            spent: 0,
            dead: false,
        }
    }

    /// Cut the power after `bytes` more bytes of writes.
    pub fn cut_after(&mut self, bytes: usize) {
        self.budget = Some(bytes);
    }

    /// Power back on: what was written stays, the budget is gone.
    pub fn power_on(&mut self) {
        self.budget = None;
        self.dead = false;
    }

    /// Where a slot starts in its buffer, aligned as policy-core's reader needs.
    fn base(v: &[u8]) -> usize {
        v.as_ptr().align_offset(ALIGN)
    }

    fn region(&mut self, region: Region) -> Result<&mut [u8], StorageError> {
        match region {
            Region::Slot(s) => {
                let v = self
                    .slots
                    .get_mut(s as usize)
                    .ok_or(StorageError::OutOfBounds)?;
                let b = Self::base(v);
                Ok(&mut v[b..b + SLOT_BYTES])
            }
            Region::Record(c) => self
                .records
                .get_mut(c as usize)
                .map(|v| v.as_mut_slice())
                .ok_or(StorageError::OutOfBounds),
        }
    }

    /// Takes `cost` bytes of the budget; how many of them may still be written.
    fn spend(&mut self, cost: usize) -> usize {
        if self.dead {
            return 0;
        }
        let allowed = match self.budget.as_mut() {
            Some(b) => {
                let n = cost.min(*b);
                *b -= n;
                if n < cost {
                    self.dead = true;
                }
                n
            }
            None => cost,
        };
        self.spent += allowed;
        allowed
    }

    /// Flips `mask` into byte `at` of slot `slot` (storage corruption, not a write).
    pub fn corrupt(&mut self, slot: u8, at: usize, mask: u8) {
        self.region(Region::Slot(slot)).unwrap()[at] ^= mask;
    }
}

impl Storage for SimFlash {
    fn capacity(&self, region: Region) -> usize {
        match region {
            Region::Slot(s) if s <= 1 => SLOT_BYTES,
            Region::Record(c) if c <= 1 => RECORD_BYTES,
            _ => 0,
        }
    }

    fn read(&self, region: Region, offset: usize, out: &mut [u8]) -> Result<(), StorageError> {
        let bytes: &[u8] = match region {
            Region::Slot(s) => self.mapped(s).ok_or(StorageError::OutOfBounds)?,
            Region::Record(c) => self
                .records
                .get(c as usize)
                .ok_or(StorageError::OutOfBounds)?,
        };
        let src = bytes
            .get(offset..offset + out.len())
            .ok_or(StorageError::OutOfBounds)?;
        out.copy_from_slice(src);
        Ok(())
    }

    fn write(&mut self, region: Region, offset: usize, data: &[u8]) -> Result<(), StorageError> {
        if self
            .region(region)?
            .get(offset..offset + data.len())
            .is_none()
        {
            return Err(StorageError::OutOfBounds);
        }
        let n = self.spend(data.len());
        let dst = self.region(region)?;
        // Flash programming only clears bits.
        for (d, s) in dst[offset..offset + n].iter_mut().zip(data) {
            *d &= *s;
        }
        if n < data.len() {
            return Err(StorageError::Device);
        }
        Ok(())
    }

    fn erase(&mut self, region: Region) -> Result<(), StorageError> {
        self.region(region)?;
        if self.spend(1) == 0 {
            return Err(StorageError::Device);
        }
        self.region(region)?.fill(0xFF);
        Ok(())
    }

    fn mapped(&self, slot: u8) -> Option<&[u8]> {
        let v = self.slots.get(slot as usize)?;
        let b = Self::base(v);
        v.get(b..b + SLOT_BYTES)
    }
}

pub fn key(seed: u8) -> SigningKey {
    SigningKey::from_bytes(&[seed; 32])
}

/// The model every bundle here is for: test-support's small agent with a cross-attention
/// projector (bottleneck 64 values, 28 actions).
pub fn config() -> Config {
    small_config(policy_core::Projector::CrossAttention {
        queries: 2,
        heads: 2,
    })
}

/// A model's blob, its golden trace, and the signed metadata of both.
#[derive(Clone)]
pub struct Bundle {
    pub image: Vec<u8>,
    pub trace: Vec<u8>,
    pub meta: Metadata,
    pub signature: [u8; 64],
}

impl Bundle {
    /// Image then trace, the bytes the host streams.
    pub fn payload(&self) -> Vec<u8> {
        [self.image.as_slice(), &self.trace].concat()
    }

    pub fn metadata(&self) -> [u8; update::METADATA_LEN] {
        self.meta.encode()
    }

    /// Signs the metadata again with `key` (after a test changed it).
    pub fn resign(&mut self, key: &SigningKey) {
        self.signature = key.sign(&self.meta.signed_message()).to_bytes();
    }
}

/// A golden trace of `steps` steps of `model` (what the trainer's trace would be): random
/// bottlenecks and odometry, the model's own actions and logits.
pub fn golden_trace(model: &Model<'_>, seed: u64, steps: usize, logit_tol: f32) -> Vec<u8> {
    let config = model.config();
    let mut rng = Rng::new(seed);
    let goal = PolarGoal { r: 4.0, phi: 0.5 };
    let mut w = TraceWriter::new(
        InputKind::Bottleneck,
        config.bottleneck(),
        config.num_actions,
        logit_tol,
        goal,
    );
    let req = model.requirements();
    let (mut scratch, mut hidden) = (vec![0.0; req.scratch_f32], vec![0.0; req.hidden_f32]);
    let mut episode = Episode::new(config, &mut hidden).unwrap();
    episode.start(goal).unwrap();
    for s in 0..steps {
        let input: Vec<f32> = (0..config.bottleneck())
            .map(|_| rng.symmetric(1.0))
            .collect();
        let odom = Odometry {
            x: 0.1 * s as f32,
            y: rng.symmetric(0.2),
            theta: rng.symmetric(0.3),
            v: 0.3,
            w: rng.symmetric(0.5),
        };
        let out = model
            .step_bottleneck(&mut scratch, &mut episode, &input, &odom)
            .unwrap();
        w.step(&odom, &input, out.action as u16, out.logits())
            .unwrap();
    }
    w.finish()
}

/// The bundle of the random model `seed` with security counter `counter`, signed by `key`.
pub fn bundle(seed: u64, counter: u32, key: &SigningKey) -> Bundle {
    let blob = random_blob(&config(), seed, -2.0);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let trace = golden_trace(&model, seed ^ 0x5EED, 4, 1e-4);
    let image = blob.as_bytes().to_vec();
    let meta = Metadata {
        image_sha256: Sha256::digest(&image).into(),
        image_len: image.len() as u32,
        security_counter: counter,
        trace_sha256: Sha256::digest(&trace).into(),
        trace_len: trace.len() as u32,
    };
    let signature = key.sign(&meta.signed_message()).to_bytes();
    Bundle {
        image,
        trace,
        meta,
        signature,
    }
}

/// `new` with `trace` as its golden trace, signed again by `key`.
pub fn with_trace(mut new: Bundle, trace: Vec<u8>, key: &SigningKey) -> Bundle {
    new.meta.trace_sha256 = Sha256::digest(&trace).into();
    new.meta.trace_len = trace.len() as u32;
    new.trace = trace;
    new.resign(key);
    new
}

/// A bundle for `image_seed`'s model carrying the golden trace of `trace_seed`'s (a blob
/// exported from the wrong checkpoint): it verifies, and its trace fails.
pub fn wrong_trace_bundle(
    image_seed: u64,
    trace_seed: u64,
    counter: u32,
    key: &SigningKey,
) -> Bundle {
    let other = AlignedBuf::from_bytes(&bundle(trace_seed, counter, key).image);
    let trace = golden_trace(&Model::from_bytes(other.as_bytes()).unwrap(), 9, 4, 1e-4);
    with_trace(bundle(image_seed, counter, key), trace, key)
}

pub fn image_of(bundle: &Bundle, slot: u8) -> Image {
    Image {
        slot,
        len: bundle.meta.image_len,
        sha256: bundle.meta.image_sha256,
    }
}

/// A flash provisioned at the factory with `factory` in slot 0 and its counter installed.
pub fn provisioned(factory: &Bundle) -> (SimFlash, Stored) {
    let mut flash = SimFlash::new();
    flash.erase(Region::Slot(0)).unwrap();
    flash.write(Region::Slot(0), 0, &factory.image).unwrap();
    let rec = Record::provisioned(image_of(factory, 0), factory.meta.security_counter);
    let stored = record::provision(&mut flash, rec).unwrap();
    (flash, stored)
}

/// Buffers for the golden trace of any [`config`] model.
pub struct Buffers {
    scratch: Vec<f32>,
    hidden: Vec<f32>,
    input: Vec<f32>,
}

impl Buffers {
    pub fn new() -> Self {
        let blob: AlignedBuf = random_blob(&config(), 1, 0.0);
        let req = Model::from_bytes(blob.as_bytes()).unwrap().requirements();
        Buffers {
            scratch: vec![0.0; req.scratch_f32],
            hidden: vec![0.0; req.hidden_f32],
            input: vec![0.0; config().bottleneck()],
        }
    }

    pub fn lend(&mut self) -> TraceBuffers<'_> {
        TraceBuffers {
            scratch: &mut self.scratch,
            hidden: &mut self.hidden,
            input: &mut self.input,
        }
    }
}

/// Begins (or resumes) `bundle`'s update and streams `payload` (its payload, a prefix of it
/// for a cut session, or a tampered copy) in `chunk`-byte chunks from the offset the updater
/// wants, calling `between` with the next offset after every chunk (where a test polls the
/// running controller). Returns the offset wanted at the end; stops at the first refusal.
#[allow(clippy::too_many_arguments)]
pub fn stream(
    flash: &mut SimFlash,
    stored: &Stored,
    updater: &mut Updater,
    bundle: &Bundle,
    payload: &[u8],
    public: &[u8; 32],
    chunk: usize,
    mut between: impl FnMut(u32),
) -> Result<u32, Refusal> {
    let mut next = updater.begin(flash, stored, &bundle.metadata(), &bundle.signature, public)?;
    while (next as usize) < payload.len() {
        let end = (next as usize + chunk).min(payload.len());
        next = updater.chunk(flash, next, &payload[next as usize..end])?;
        between(next);
    }
    Ok(next)
}

/// Streams `bundle` in `chunk`-byte chunks from wherever the updater wants, then finishes
/// and confirms: the whole update as the controller runs it. Stops at the first refusal.
pub fn install(
    flash: &mut SimFlash,
    stored: &mut Stored,
    updater: &mut Updater,
    bundle: &Bundle,
    public: &[u8; 32],
    chunk: usize,
) -> Result<Image, Refusal> {
    stream(
        flash,
        stored,
        updater,
        bundle,
        &bundle.payload(),
        public,
        chunk,
        |_| {},
    )?;
    let pending: Pending = updater.finish(flash, stored)?;
    update::confirm(flash, stored, &pending, Buffers::new().lend())
}

/// The record a reboot reads and writes, and whether the image it names is whole.
pub fn reboot(flash: &mut SimFlash) -> update::Boot {
    flash.power_on();
    let boot = update::boot(flash).expect("a provisioned board always boots");
    assert!(
        update::holds(flash, &boot.active()),
        "the active slot does not hold the recorded image: half-installed"
    );
    boot
}
