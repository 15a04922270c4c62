//! Signed blobs (feature `signed-blobs`): at boot, before the blob is even parsed, its
//! Ed25519 signature must verify against the public key build.rs compiled in. A refused blob
//! never runs: the refusal goes to the console and the link, and QEMU exits with
//! [`EXIT_REFUSED`], distinct from a fault's 1.

use cortex_m_semihosting::hprintln;
use firmware_bridge::control::{UPLINK_FRAMED, UPLINK_PACKET};
use firmware_bridge::signed_blob::{
    signature_error_code, verify_signed_blob, SignatureError, PUBLIC_KEY_LEN,
};
use firmware_bridge::wire::{FaultCode, Status, Uplink};
use firmware_bridge::{Encoder, Faults};

use crate::transport::Transport;

/// NAVPOLICY_FIRMWARE_PUBLIC_KEY, 32 bytes (build.rs checked the length).
pub const PUBLIC_KEY: [u8; PUBLIC_KEY_LEN] =
    *include_bytes!(concat!(env!("OUT_DIR"), "/public_key.bin"));

/// The embedded blob's signature as the file was, whatever its length: a wrong one is refused
/// here, at boot, like any other bad signature.
pub static EMBEDDED_SIGNATURE: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/model.sig"));

/// QEMU's exit status when the signature is refused.
pub const EXIT_REFUSED: usize = 3;

/// Verifies `signature` over `blob`; on a refusal, reports it and never returns.
pub fn require(blob: &[u8], signature: &[u8], link: &mut dyn Transport) {
    if let Err(e) = verify_signed_blob(blob, signature, &PUBLIC_KEY) {
        refuse(&e, link);
    }
    hprintln!("signature ok: the blob verifies against the compiled-in key");
}

/// The refusal on the console and, once, a `Fault::ModelInvalid` (the signature's code) and a
/// `Status` on the link; then the exit. No controller exists, so no command is ever sent: the
/// wheels stay at zero. Where no semihosting host ends the run, the core halts.
fn refuse(e: &SignatureError, link: &mut dyn Transport) -> ! {
    let (code, detail) = signature_error_code(e);
    hprintln!("signature refused: {}: never driving", e);
    let mut out = [0u8; UPLINK_FRAMED];
    let mut uplink: Encoder<UPLINK_PACKET> = Encoder::new();
    let status = Status {
        mode: 0,
        faults: Faults::LINK_CLOSED,
        session: 0,
        episode: 0,
        counters: Default::default(),
    };
    for msg in [
        Uplink::Fault(FaultCode::ModelInvalid { code, detail }),
        Uplink::Status(status),
    ] {
        if let Ok(n) = uplink.encode(&msg, &mut out) {
            link.write(&out[..n]);
        }
    }
    exit_with(EXIT_REFUSED);
    cortex_m::interrupt::disable();
    loop {
        cortex_m::asm::wfi();
    }
}

/// Ends the QEMU run with `status` (semihosting `SYS_EXIT_EXTENDED`; plain `SYS_EXIT` on a
/// 32-bit core can only say 0 or 1).
fn exit_with(status: usize) {
    const SYS_EXIT_EXTENDED: usize = 0x20;
    const ADP_STOPPED_APPLICATION_EXIT: usize = 0x2_0026;
    let block = [ADP_STOPPED_APPLICATION_EXIT, status];
    // SAFETY: a semihosting call whose argument is a two-word block that lives across the
    // call; the host reads it and does not write memory.
    unsafe {
        cortex_m_semihosting::syscall(SYS_EXIT_EXTENDED, &block);
    }
}
