//! The trusted record: which slot runs, the security counter installed, an update waiting
//! for its confirmation, and the boot counter. Two copies, each with a sequence number and a
//! CRC-32; the newest valid one wins (serial-number order, so the sequence may wrap).
//!
//! A copy, little-endian, [`RECORD_LEN`] bytes:
//!
//! ```text
//! 0  magic "NPTR"          4  seq u32             8  boot u32       12 installed counter u32
//! 16 active slot u8        17 state u8 (0 confirmed, 1 pending)     18 pending slot u8, pad u8
//! 20 active length u32     24 active SHA-256 [32]
//! 56 pending counter u32   60 pending length u32  64 pending SHA-256 [32]
//! 96 crc32 of bytes 0..96
//! ```

use super::{Region, Storage, StorageError};
use crate::crc::crc32;

/// Bytes of one record copy.
pub const RECORD_LEN: usize = 100;
const MAGIC: &[u8; 4] = b"NPTR";
const BODY: usize = RECORD_LEN - 4;

/// What an installed image is: where, how long, its SHA-256.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Image {
    pub slot: u8,
    pub len: u32,
    pub sha256: [u8; 32],
}

/// Whether an installed image waits for its golden trace.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UpdateState {
    /// The active image is confirmed; nothing pending.
    Confirmed,
    /// `image` is written and its hash checked, and its security counter is `counter`; it has
    /// not passed its golden trace yet, so the active image still runs. A boot that finds
    /// this state reverts it (MCUboot's test swap that was not confirmed).
    Pending { image: Image, counter: u32 },
}

/// The record's contents.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Record {
    /// Incremented by each write; the newest valid copy wins.
    pub seq: u32,
    /// Incremented at every boot (before the link opens): the controller's freshness.
    pub boot: u32,
    /// The security counter of the confirmed image: an update below it is refused.
    pub installed_counter: u32,
    pub active: Image,
    pub state: UpdateState,
}

/// Why no record could be read.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RecordError {
    /// Neither copy is valid: the board was never provisioned (or both copies were damaged
    /// outside this code's writes).
    NoValidCopy,
    Storage(StorageError),
}

/// A record and the copy it was read from (the next write goes to the other one).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Stored {
    pub copy: u8,
    pub record: Record,
}

fn put_u32(b: &mut [u8], at: usize, v: u32) {
    if let Some(d) = b.get_mut(at..at + 4) {
        d.copy_from_slice(&v.to_le_bytes());
    }
}

fn get_u32(b: &[u8], at: usize) -> u32 {
    let mut w = [0u8; 4];
    if let Some(s) = b.get(at..at + 4) {
        w.copy_from_slice(s);
    }
    u32::from_le_bytes(w)
}

fn get_hash(b: &[u8], at: usize) -> [u8; 32] {
    let mut h = [0u8; 32];
    if let Some(s) = b.get(at..at + 32) {
        h.copy_from_slice(s);
    }
    h
}

fn put_image(b: &mut [u8], at: usize, image: &Image) {
    put_u32(b, at, image.len);
    if let Some(d) = b.get_mut(at + 4..at + 36) {
        d.copy_from_slice(&image.sha256);
    }
}

impl Record {
    /// The first record of a board provisioned with `image` (the factory model) and its
    /// security counter.
    pub const fn provisioned(image: Image, counter: u32) -> Self {
        Record {
            seq: 0,
            boot: 0,
            installed_counter: counter,
            active: image,
            state: UpdateState::Confirmed,
        }
    }

    pub fn encode(&self) -> [u8; RECORD_LEN] {
        let mut b = [0u8; RECORD_LEN];
        b[..4].copy_from_slice(MAGIC);
        put_u32(&mut b, 4, self.seq);
        put_u32(&mut b, 8, self.boot);
        put_u32(&mut b, 12, self.installed_counter);
        b[16] = self.active.slot;
        put_image(&mut b, 20, &self.active);
        if let UpdateState::Pending { image, counter } = self.state {
            b[17] = 1;
            b[18] = image.slot;
            put_u32(&mut b, 56, counter);
            put_image(&mut b, 60, &image);
        }
        let crc = crc32(&b[..BODY]);
        put_u32(&mut b, BODY, crc);
        b
    }

    /// The record in `b`, if it is a whole, valid copy.
    pub fn decode(b: &[u8]) -> Option<Self> {
        let b = b.get(..RECORD_LEN)?;
        if b.get(..4)? != MAGIC || crc32(b.get(..BODY)?) != get_u32(b, BODY) {
            return None;
        }
        let slot = |s: u8| (s <= 1).then_some(s);
        let active = Image {
            slot: slot(*b.get(16)?)?,
            len: get_u32(b, 20),
            sha256: get_hash(b, 24),
        };
        let state = match *b.get(17)? {
            0 => UpdateState::Confirmed,
            1 => UpdateState::Pending {
                image: Image {
                    slot: slot(*b.get(18)?)?,
                    len: get_u32(b, 60),
                    sha256: get_hash(b, 64),
                },
                counter: get_u32(b, 56),
            },
            _ => return None,
        };
        Some(Record {
            seq: get_u32(b, 4),
            boot: get_u32(b, 8),
            installed_counter: get_u32(b, 12),
            active,
            state,
        })
    }
}

fn read_copy(storage: &impl Storage, copy: u8) -> Result<Option<Record>, StorageError> {
    let mut b = [0u8; RECORD_LEN];
    storage.read(Region::Record(copy), 0, &mut b)?;
    Ok(Record::decode(&b))
}

/// The newest valid record copy.
pub fn read(storage: &impl Storage) -> Result<Stored, RecordError> {
    let a = read_copy(storage, 0).map_err(RecordError::Storage)?;
    let b = read_copy(storage, 1).map_err(RecordError::Storage)?;
    match (a, b) {
        (Some(a), Some(b)) if crate::decision::newer(b.seq, a.seq) => {
            Ok(Stored { copy: 1, record: b })
        }
        (Some(a), _) => Ok(Stored { copy: 0, record: a }),
        (None, Some(b)) => Ok(Stored { copy: 1, record: b }),
        (None, None) => Err(RecordError::NoValidCopy),
    }
}

/// Writes `next` (its `seq` set to one past `current`'s) into the copy `current` was not
/// read from, and reads it back. Until this returns `Ok`, `current` is what a reboot reads.
pub fn commit(
    storage: &mut impl Storage,
    current: &Stored,
    mut next: Record,
) -> Result<Stored, StorageError> {
    next.seq = current.record.seq.wrapping_add(1);
    let copy = super::other(current.copy);
    let region = Region::Record(copy);
    storage.erase(region)?;
    storage.write(region, 0, &next.encode())?;
    match read_copy(storage, copy)? {
        Some(r) if r == next => Ok(Stored { copy, record: next }),
        _ => Err(StorageError::Device),
    }
}

/// Writes the first record into both copies (provisioning, at the factory).
pub fn provision(storage: &mut impl Storage, record: Record) -> Result<Stored, StorageError> {
    for copy in 0..2 {
        storage.erase(Region::Record(copy))?;
    }
    storage.write(Region::Record(0), 0, &record.encode())?;
    Ok(Stored { copy: 0, record })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(slot: u8, byte: u8) -> Image {
        Image {
            slot,
            len: 1234,
            sha256: [byte; 32],
        }
    }

    #[test]
    fn round_trips_and_any_flipped_bit_is_refused() {
        let r = Record {
            seq: 7,
            boot: 3,
            installed_counter: 9,
            active: image(1, 0xAB),
            state: UpdateState::Pending {
                image: image(0, 0xCD),
                counter: 10,
            },
        };
        let b = r.encode();
        assert_eq!(Record::decode(&b), Some(r));
        for i in 0..RECORD_LEN * 8 {
            let mut c = b;
            c[i / 8] ^= 1 << (i % 8);
            assert_eq!(Record::decode(&c), None, "bit {i}");
        }
        assert_eq!(Record::decode(&b[..RECORD_LEN - 1]), None);
    }
}
