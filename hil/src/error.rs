//! What can go wrong running the firmware under QEMU. Messages that follow the emulator's
//! console carry it, so a failure shows what the firmware said last.

use std::process::ExitStatus;

use policy_core::BlobError;

#[derive(Debug, thiserror::Error)]
pub enum HilError {
    #[error("no paper config `{name}`")]
    NoPaperConfig { name: String },
    #[error("hil needs BLOB and TRACE, or --paper")]
    NoBlob,
    #[error("no firmware at {} (build it with scripts/test.sh, or pass --firmware)", .path.display())]
    NoFirmware { path: std::path::PathBuf },
    #[error(
        "the blob ({bytes} bytes) does not fit {board}'s blob memory ({size} bytes at {addr:#x})"
    )]
    BlobTooLarge {
        bytes: usize,
        board: &'static str,
        size: usize,
        addr: u64,
    },
    /// The host refuses the blob and `--embedded` was asked for: the firmware's flash holds
    /// another one, so the refusal cannot be tested on the target that way.
    #[error("{label}: {error} (a refused blob is tested through the board's blob memory; drop --embedded)")]
    RefusedEmbedded { label: String, error: BlobError },
    /// The loopback socket QEMU's serial port connects to.
    #[error("link socket: {0}")]
    Socket(#[source] std::io::Error),
    #[error("QEMU exited ({status}) before connecting its serial port:\n{console}")]
    ExitedBeforeConnect { status: ExitStatus, console: String },
    #[error("QEMU did not connect its serial port within 20 s:\n{console}")]
    NoConnect { console: String },
    #[error("link to QEMU closed: {source}\n{console}")]
    LinkWrite {
        #[source]
        source: std::io::Error,
        console: String,
    },
    #[error("the firmware exited ({status}) mid-session:\n{console}")]
    FirmwareExited { status: ExitStatus, console: String },
    #[error("the controller never reported the Hello accepted (its counters stood still for {seconds} s):\n{console}")]
    NoHello { seconds: u32, console: String },
    #[error("the link closed mid-session:\n{console}")]
    LinkClosed { console: String },
    #[error("frame {frame}: {chunks} feature chunks of {tokens_per_chunk} tokens, more than a frame may have (65535)")]
    TooManyChunks {
        frame: u32,
        chunks: usize,
        tokens_per_chunk: usize,
    },
    #[error("lockstep FIFO {}: {source}", .path.display())]
    Fifo {
        path: std::path::PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("lockstep link: reading the firmware's FIFO: {0}")]
    LockstepRead(#[source] std::io::Error),
    #[error("lockstep link: writing the firmware's FIFO: {0}")]
    LockstepWrite(#[source] std::io::Error),
    #[error("lockstep link: the reader of the firmware's FIFO stopped")]
    LockstepStopped,
    #[error("lockstep link: the firmware wrote an unknown record tag {tag:#04x} (a firmware of another version? rebuild it with scripts/test.sh)")]
    LockstepRecord { tag: u8 },
    #[error("lockstep link: no round from the firmware within {seconds} s (a firmware without the lockstep link? rebuild it with scripts/test.sh, or pass --link uart):\n{console}")]
    LockstepSilent { seconds: u64, console: String },
    #[error("firmware poll log: unknown record tag {tag:#04x} at byte {at}")]
    PollLogTag { tag: u8, at: usize },
    /// An `R` record: a firmware from before the per-round poll counts (rebuild it).
    #[error("firmware poll log: an `R` round record at byte {at}, from a firmware older than this host's replay (rebuild it with scripts/test.sh)")]
    PollLogOutdated { at: usize },
    #[error("replay diverged at {ms} ms: the firmware's round consumed {} bytes in {} polls, the host's {} bytes in {} polls", .firmware.consumed, .firmware.polls, .host.consumed, .host.polls)]
    ReplayDiverged {
        ms: u32,
        firmware: super::poll_replay::Round,
        host: super::poll_replay::Round,
    },
}
