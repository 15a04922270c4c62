//! Where the model comes from: the blob embedded in flash, or an image QEMU's loader placed
//! in the board's large memory (`policy-tools hil` does that): a 64-byte header of
//! little-endian u32s (magic `NPBX`, the byte length of what follows or 0 for the embedded
//! blob, the number of benchmark steps to run at boot or 0, the link: 0 UART0, 1 the
//! lockstep FIFOs; words 4 to 9 optionally the supervisor's lidar zones: `ZONE`, then stop
//! length and half-width, slowdown length and half-width, slowdown ratio as f32, so
//! `policy-tools drive --board` runs the zones of the simulated robot), then the blob.
//! Without a header the link is UART0. Firmware built
//! with `signed-blobs` reads the blob's detached signature right after it in the image (the
//! blob's own header declares where the blob ends).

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

/// The transport the loader's header asks for (transport.rs).
pub enum Link {
    Uart,
    Lockstep,
}

/// The header's link word, if it is not one this firmware knows.
pub struct UnknownLink(pub u32);

pub fn link() -> Result<Link, UnknownLink> {
    if header_word(0) != SLOT_MAGIC {
        return Ok(Link::Uart);
    }
    match header_word(3) {
        0 => Ok(Link::Uart),
        1 => Ok(Link::Lockstep),
        other => Err(UnknownLink(other)),
    }
}

/// The `ZONE` marker of the header's zones (word 4).
const ZONES_MAGIC: u32 = u32::from_le_bytes(*b"ZONE");

/// The lidar zones the loader's header gives, if it gives any (else the bridge's defaults).
pub fn zones() -> Option<firmware_bridge::supervisor::Zones> {
    use firmware_bridge::supervisor::{Zone, Zones};
    if header_word(0) != SLOT_MAGIC || header_word(4) != ZONES_MAGIC {
        return None;
    }
    let f = |i: usize| f32::from_bits(header_word(i));
    Some(Zones {
        stop: Zone {
            length: f(5),
            half_width: f(6),
        },
        slowdown: Zone {
            length: f(7),
            half_width: f(8),
        },
        slowdown_ratio: f(9),
    })
}

/// Benchmark steps the loader's header asks for (0: none).
pub fn bench_steps() -> u32 {
    if header_word(0) == SLOT_MAGIC {
        header_word(2)
    } else {
        0
    }
}

/// The blob and its detached signature: the embedded blob's from build time, an image's
/// after its blob. An image too short for its blob's declared size has no signature (and a
/// blob that cannot load).
#[cfg(feature = "signed-blobs")]
pub fn signed(source: &Source, payload: &'static [u8]) -> (&'static [u8], &'static [u8]) {
    match source {
        Source::Embedded => (payload, crate::signature::EMBEDDED_SIGNATURE),
        Source::External { .. } => {
            let declared = payload
                .get(policy_core::blob::field::TOTAL_SIZE)
                .and_then(|b| b.try_into().ok())
                .map_or(usize::MAX, |b| u32::from_le_bytes(b) as usize);
            payload.split_at_checked(declared).unwrap_or((payload, &[]))
        }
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
