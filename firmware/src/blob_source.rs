//! Where the model comes from: the blob embedded in flash, or an image QEMU's loader placed
//! in the board's large memory (`policy-tools hil` does that): a 64-byte header of
//! little-endian u32s (magic `NPBX`, the blob's byte length or 0 for the embedded blob, the
//! number of benchmark steps to run at boot or 0), then the blob.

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

pub fn embedded_len() -> usize {
    EMBEDDED_LEN
}

fn header_word(i: usize) -> u32 {
    let header = board::EXTERNAL_SLOT as *const u32;
    // SAFETY: the slot is RAM in this board's memory map (board.rs), word aligned, and the
    // header's words are inside it; reading has no side effects. QEMU zeroes it unless its
    // loader put an image there.
    unsafe { core::ptr::read_volatile(header.add(i)) }
}

/// Benchmark steps the loader's header asks for (0: none).
pub fn bench_steps() -> u32 {
    if header_word(0) == SLOT_MAGIC {
        header_word(2)
    } else {
        0
    }
}

/// The blob to run and where it is.
pub fn select() -> (Source, &'static [u8]) {
    let (magic, len) = (header_word(0), header_word(1) as usize);
    if magic == SLOT_MAGIC && len > 0 && len <= board::EXTERNAL_SLOT_BYTES - SLOT_HEADER {
        let addr = board::EXTERNAL_SLOT + SLOT_HEADER;
        // SAFETY: `len` bytes from `addr` lie inside the slot (checked above); nothing writes
        // the slot while the firmware runs, so a shared 'static view is sound.
        let bytes = unsafe { core::slice::from_raw_parts(addr as *const u8, len) };
        (Source::External { addr }, bytes)
    } else {
        (Source::Embedded, EMBEDDED.bytes())
    }
}
