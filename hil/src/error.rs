//! What can go wrong running the firmware under QEMU. Messages that follow the emulator's
//! console carry it, so a failure shows what the firmware said last.

use std::process::ExitStatus;

use host_transport::TransportError;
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
    #[error("the firmware exited ({status}) mid-session:\n{console}")]
    FirmwareExited { status: ExitStatus, console: String },
    #[error("the controller never reported the Hello accepted (its counters stood still for {seconds} s):\n{console}")]
    NoHello { seconds: u32, console: String },
    /// A model update had no outcome in time (`policy-tools deploy`).
    #[error("the update had no outcome in time (last stage {}, {acked} of {total} bytes acknowledged):\n{console}", .stage.as_deref().unwrap_or("none"))]
    UpdateTimedOut {
        stage: Option<String>,
        acked: u32,
        total: usize,
        console: String,
    },
    #[error("the link closed mid-session:\n{console}")]
    LinkClosed { console: String },
    /// Opening the link's pipe (QEMU's pty at the rate asked for).
    #[error("{0}")]
    Transport(#[source] TransportError),
    /// The pipe failed mid-session: the device went away (QEMU's pty closed, a USB adapter
    /// pulled) or the far end closed.
    #[error("the link went down mid-session: {error}{}\n{console}", .exited.map(|s| format!("; QEMU exited ({s})")).unwrap_or_default())]
    LinkLost {
        #[source]
        error: TransportError,
        exited: Option<ExitStatus>,
        console: String,
    },
    /// `--unplug-after`: the host closed its end mid-session, as a cable pulled out would.
    #[error("the link was unplugged after frame {frame} ({name}): {verdict}")]
    Unplugged {
        frame: usize,
        name: String,
        verdict: String,
    },
    /// `--unplug-after` needs a line to pull (the lockstep FIFOs are not one).
    #[error("drive --board runs a lidar agent (a blob of the lidar projector kind); this blob's projector is not one")]
    PilNeedsLidar,
    #[error("drive --board takes --link lockstep or --link serial")]
    PilLink,
    #[error("the sim's {sim} lidar beams are not a multiple of the blob's {agent} (set lidar.beams in the sim config)")]
    PilBeams { sim: usize, agent: usize },
    #[error("--unplug-after needs --link serial or --link uart")]
    UnplugNeedsLine,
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
