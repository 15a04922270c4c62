//! Where the model comes from: the blob embedded in flash, or an image QEMU's loader placed
//! in the board's large memory (`policy-tools hil` does that): a 64-byte header, magic
//! `NPBX` and the blob's byte length as little-endian u32s, then the blob.

use policy_core::AlignedBlob;

use crate::board;

const EMBEDDED_LEN: usize = include_bytes!(concat!(env!("OUT_DIR"), "/model.blob")).len();

/// The demo model, in the board's flash (`.model` section, boards/*/memory.x).
#[link_section = ".model"]
static EMBEDDED: AlignedBlob<[u8; EMBEDDED_LEN]> =
    AlignedBlob(*include_bytes!(concat!(env!("OUT_DIR"), "/model.blob")));

pub const SLOT_MAGIC: u32 = u32::from_le_bytes(*b"NPBX");
pub const SLOT_HEADER: usize = 64;

pub enum Source {
    Embedded,
    External { addr: usize },
}

/// The blob to run and where it is.
pub fn select() -> (Source, &'static [u8]) {
    let header = board::EXTERNAL_SLOT as *const u32;
    // SAFETY: the slot is RAM in this board's memory map (board.rs), word aligned; reading
    // it has no side effects. QEMU zeroes it unless its loader put an image there.
    let (magic, len) = unsafe {
        (
            core::ptr::read_volatile(header),
            core::ptr::read_volatile(header.add(1)) as usize,
        )
    };
    if magic == SLOT_MAGIC && len <= board::EXTERNAL_SLOT_BYTES - SLOT_HEADER {
        let addr = board::EXTERNAL_SLOT + SLOT_HEADER;
        // SAFETY: `len` bytes from `addr` lie inside the slot (checked above); nothing writes
        // the slot while the firmware runs, so a shared 'static view is sound.
        let bytes = unsafe { core::slice::from_raw_parts(addr as *const u8, len) };
        (Source::External { addr }, bytes)
    } else {
        (Source::Embedded, EMBEDDED.bytes())
    }
}
