//! Two model slots and a small trusted record (issue 26), over storage the firmware provides.
//!
//! The storage holds four regions: two slots, each large enough for a blob and its golden
//! trace, and two copies of the [`record::Record`] (which slot is active, the security counter
//! installed, an update pending confirmation, the boot counter). The active slot is never
//! written while it is active: an update goes to the other one, and only a record write
//! switches. A record write goes to the copy that does not hold the newest record, with a
//! sequence number one higher and a CRC, so a power cut at any byte leaves the old record
//! (the torn copy fails its CRC) or the new one: the A/B scheme of MCUboot's swap status.
//!
//! [`Storage`] is what a board implements (internal flash, external QSPI, QEMU's RAM, a
//! test's simulated flash); nothing here allocates or panics.

pub mod record;

pub use record::{Record, RecordError, Stored, UpdateState};

/// One of the storage's regions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Region {
    /// Model slot 0 or 1.
    Slot(u8),
    /// Copy 0 or 1 of the trusted record.
    Record(u8),
}

/// Why a storage operation failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StorageError {
    /// Offset or length outside the region, or a region that does not exist.
    OutOfBounds,
    /// The device refused or did not finish the operation (on a simulated device: the power
    /// was cut).
    Device,
}

/// The slots and record copies of a board. Writes may be torn at any byte by a power cut;
/// the slot and record logic above never relies on a write having completed unless it
/// returned `Ok`.
pub trait Storage {
    /// Bytes of `region`.
    fn capacity(&self, region: Region) -> usize;
    /// Reads `out.len()` bytes of `region` from `offset`.
    fn read(&self, region: Region, offset: usize, out: &mut [u8]) -> Result<(), StorageError>;
    /// Writes `data` into `region` at `offset` (erased bytes, as flash needs).
    fn write(&mut self, region: Region, offset: usize, data: &[u8]) -> Result<(), StorageError>;
    /// Erases the whole of `region`.
    fn erase(&mut self, region: Region) -> Result<(), StorageError>;
    /// The slot's bytes as the CPU reads them (flash is memory-mapped on the boards), for
    /// `Model::from_bytes` in place; aligned as policy-core requires. `None` if not mapped.
    fn mapped(&self, slot: u8) -> Option<&[u8]>;
}

/// The other slot.
pub const fn other(slot: u8) -> u8 {
    if slot == 0 {
        1
    } else {
        0
    }
}
