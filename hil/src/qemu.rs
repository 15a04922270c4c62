//! QEMU as a child process: the board, the firmware ELF, the link (UART0 on a loopback TCP
//! socket QEMU connects to, UART0 as a pseudo-terminal opened through the serial-port code a
//! robot's `/dev/ttyACM0` takes, or the lockstep FIFOs in QEMU's working directory), UART1's
//! poll log in a file, semihosting output captured. Dropping a [`Qemu`] kills the emulator and
//! removes its files, on every path out of `hil`.

use std::io::{ErrorKind, Read};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use firmware_bridge::supervisor::Zones;
use host_transport::{Serial, Tcp, Transport as Pipe};

use crate::error::HilError;
use crate::lockstep::{self, Lockstep};
use crate::run_error::RunError;

/// The two boards the firmware is built for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Board {
    /// MPS2 AN500, Cortex-M7.
    #[value(name = "mps2-an500")]
    Mps2An500,
    /// MPS3 AN547, Cortex-M55.
    #[value(name = "mps3-an547")]
    Mps3An547,
}

impl Board {
    pub fn machine(self) -> &'static str {
        match self {
            Board::Mps2An500 => "mps2-an500",
            Board::Mps3An547 => "mps3-an547",
        }
    }

    pub fn target_triple(self) -> &'static str {
        match self {
            Board::Mps2An500 => "thumbv7em-none-eabihf",
            Board::Mps3An547 => "thumbv8m.main-none-eabihf",
        }
    }

    /// Where the firmware looks for a loader-placed blob image (firmware/src/board.rs) and
    /// how large that memory is.
    pub fn blob_slot(self) -> (u64, usize) {
        match self {
            Board::Mps2An500 => (0x6000_0000, 16 << 20),
            Board::Mps3An547 => (0x7000_0000, 256 << 20),
        }
    }

    /// The firmware as `scripts/test.sh` builds it.
    pub fn default_firmware(self) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../firmware/target")
            .join(self.target_triple())
            .join("release/navpolicy-firmware")
    }
}

/// How the firmware's link reaches the host (firmware/src/transport.rs); the slot header
/// tells the firmware which.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Transport {
    /// UART0, as a serial line on a robot: QEMU delivers its bytes as fast as the host runs
    /// it, so which round a byte lands in depends on the host's speed.
    Uart,
    /// UART0 as QEMU's pseudo-terminal (`-serial pty`, `/dev/pts/N`), opened by the host
    /// through the same serial-port code (`host-transport`'s `Serial`: baud rate, timeouts, a
    /// device gone named) a board's `/dev/ttyACM0` would take; timing as `Uart`.
    Serial,
    /// The lockstep FIFOs over semihosting, QEMU under `-icount shift=0,sleep=off`: the host
    /// answers in the firmware's time, so the whole run is a function of the trace.
    Lockstep,
}

impl Transport {
    fn slot_code(self) -> u32 {
        match self {
            // The firmware sees a UART either way: the pty is QEMU's side of it.
            Transport::Uart | Transport::Serial => 0,
            Transport::Lockstep => 1,
        }
    }
}

/// The header the firmware expects before a loader-placed blob (firmware/src/blob_source.rs).
pub const SLOT_HEADER: usize = 64;
const SLOT_MAGIC: &[u8; 4] = b"NPBX";

/// A slot image: the header (magic, blob length or 0 for the embedded blob, benchmark steps
/// to run at boot or 0, the transport), then the blob.
pub fn slot_image(blob: &[u8], bench_steps: u32, transport: Transport) -> Vec<u8> {
    slot_image_with_zones(blob, bench_steps, transport, None)
}

/// [`slot_image`] with the supervisor's lidar zones for the firmware to run (words 4 to 9:
/// `ZONE`, then the five values; firmware/src/blob_source.rs), instead of the bridge's
/// defaults: `drive --board` gives the simulated robot's, as the in-process path runs them.
pub fn slot_image_with_zones(
    blob: &[u8],
    bench_steps: u32,
    transport: Transport,
    zones: Option<Zones>,
) -> Vec<u8> {
    let mut img = vec![0u8; SLOT_HEADER];
    if let Some(z) = zones {
        img[16..20].copy_from_slice(b"ZONE");
        let values = [
            z.stop.length,
            z.stop.half_width,
            z.slowdown.length,
            z.slowdown.half_width,
            z.slowdown_ratio,
        ];
        for (i, v) in values.iter().enumerate() {
            img[20 + 4 * i..24 + 4 * i].copy_from_slice(&v.to_le_bytes());
        }
    }
    img[..4].copy_from_slice(SLOT_MAGIC);
    img[4..8].copy_from_slice(&(blob.len() as u32).to_le_bytes());
    img[8..12].copy_from_slice(&bench_steps.to_le_bytes());
    img[12..16].copy_from_slice(&transport.slot_code().to_le_bytes());
    img.extend_from_slice(blob);
    img
}

pub struct QemuConfig<'a> {
    pub qemu: &'a Path,
    pub board: Board,
    pub firmware: &'a Path,
    /// A blob to place in the board's large memory with QEMU's loader.
    pub slot_blob: Option<&'a [u8]>,
    /// `-icount shift=0`: one virtual nanosecond per emulated instruction (always so with the
    /// lockstep transport).
    pub icount: bool,
    pub transport: Transport,
    /// Benchmark steps the firmware runs at boot, then exits (0: none, run the link).
    pub bench_steps: u32,
    /// The rate the host sets on the serial port (`Transport::Serial`).
    pub baud: u32,
    /// The lidar zones the firmware's supervisor runs (`None`: the bridge's defaults).
    pub zones: Option<Zones>,
}

/// The emulator process and its files; killed and removed when dropped.
struct Process {
    child: Child,
    dir: PathBuf,
    console: Arc<Mutex<String>>,
}

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

impl Process {
    fn console(&self) -> String {
        self.console.lock().map(|c| c.clone()).unwrap_or_default()
    }

    fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// Waits for QEMU to connect its first serial port to `listener`.
    fn accept(&mut self, listener: &TcpListener) -> Result<TcpStream, RunError> {
        listener.set_nonblocking(true).map_err(HilError::Socket)?;
        self.wait_for(|_| match listener.accept() {
            Ok((s, _)) => Some(
                s.set_nonblocking(false)
                    .map(|()| s)
                    .map_err(|e| HilError::Socket(e).into()),
            ),
            Err(e) if e.kind() == ErrorKind::WouldBlock => None,
            Err(e) => Some(Err(HilError::Socket(e).into())),
        })
    }

    /// Waits for QEMU to say which pseudo-terminal UART0 is, then opens it at `baud`.
    fn open_pty(&mut self, baud: u32) -> Result<Serial, RunError> {
        self.wait_for(|p| {
            // A write the firmware does not drain for this long is a link gone.
            pty_of(&p.console()).map(|path| {
                Serial::open(&path, baud, Duration::from_secs(5))
                    .map_err(|e| HilError::Transport(e).into())
            })
        })
    }

    /// Polls `attempt` every 10 ms until it gives an answer, QEMU exits, or 20 s pass (both
    /// named with QEMU's console so far).
    fn wait_for<T>(
        &mut self,
        mut attempt: impl FnMut(&Self) -> Option<Result<T, RunError>>,
    ) -> Result<T, RunError> {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Some(answer) = attempt(self) {
                return answer;
            }
            if let Some(status) = self.exited() {
                return Err(HilError::ExitedBeforeConnect {
                    status,
                    console: self.console(),
                }
                .into());
            }
            if Instant::now() > deadline {
                return Err(HilError::NoConnect {
                    console: self.console(),
                }
                .into());
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

/// The host's end of the firmware's link: a byte pipe (the TCP socket or the pty), or the
/// lockstep FIFOs.
pub enum HostEnd {
    Stream(Box<dyn Pipe>),
    Lockstep(Lockstep),
}

/// The host's end before QEMU connects to it (or, for the pty, says where it is).
enum PendingEnd {
    Uart(TcpListener),
    Serial,
    Lockstep(Lockstep),
}

/// The pseudo-terminal QEMU made for UART0: its line `char device redirected to /dev/pts/N
/// (label serial0)`.
fn pty_of(console: &str) -> Option<PathBuf> {
    console.lines().find_map(|l| {
        let rest = l.strip_prefix("char device redirected to ")?;
        let (path, label) = rest.split_once(' ')?;
        (label.trim() == "(label serial0)").then(|| PathBuf::from(path))
    })
}

/// A running emulator. Killed (and its files removed) when dropped.
pub struct Qemu {
    process: Process,
}

impl QemuConfig<'_> {
    /// Whether emulated time is executed instructions.
    pub fn icount(&self) -> bool {
        self.icount || self.transport == Transport::Lockstep
    }
}

impl Qemu {
    pub fn start(cfg: &QemuConfig<'_>) -> Result<(Self, HostEnd), RunError> {
        if !cfg.firmware.is_file() {
            return Err(HilError::NoFirmware {
                path: cfg.firmware.to_path_buf(),
            }
            .into());
        }
        if let Some(blob) = cfg.slot_blob {
            let (addr, size) = cfg.board.blob_slot();
            if blob.len() + SLOT_HEADER > size {
                return Err(HilError::BlobTooLarge {
                    bytes: blob.len(),
                    board: cfg.board.machine(),
                    size,
                    addr,
                }
                .into());
            }
        }
        let dir = std::env::temp_dir().join(format!(
            "navpolicy-hil-{}-{}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos())
                .unwrap_or(0)
        ));
        std::fs::create_dir_all(&dir).map_err(|e| RunError::io(&dir, e))?;
        // What fails before QEMU runs leaves no folder behind.
        let cleanup = |e: RunError| {
            let _ = std::fs::remove_dir_all(&dir);
            e
        };
        // QEMU runs in `dir` (the lockstep FIFOs' names are relative): paths given relative
        // to this process's folder are made absolute; a bare program name stays a PATH lookup.
        let absolute = |p: &Path| std::path::absolute(p).map_err(|e| RunError::io(p, e));
        let firmware = absolute(cfg.firmware).map_err(cleanup)?;
        let qemu = if cfg.qemu.components().count() > 1 {
            absolute(cfg.qemu).map_err(cleanup)?
        } else {
            cfg.qemu.to_path_buf()
        };
        let mut cmd = Command::new(&qemu);
        cmd.args(["-M", cfg.board.machine(), "-nographic", "-monitor", "none"])
            .args(["-semihosting-config", "enable=on,target=native"])
            .current_dir(&dir);
        // UART0 first: the link (or nothing, in lockstep); UART1: the poll log.
        let pending = match cfg.transport {
            Transport::Uart => {
                let listener = TcpListener::bind("127.0.0.1:0")
                    .map_err(|e| cleanup(HilError::Socket(e).into()))?;
                let port = listener
                    .local_addr()
                    .map_err(|e| cleanup(HilError::Socket(e).into()))?
                    .port();
                cmd.arg("-serial").arg(format!("tcp:127.0.0.1:{port}"));
                PendingEnd::Uart(listener)
            }
            Transport::Serial => {
                cmd.args(["-serial", "pty"]);
                PendingEnd::Serial
            }
            Transport::Lockstep => {
                let end = lockstep::make_fifos(&dir).and_then(|()| Lockstep::open(&dir));
                cmd.args(["-serial", "null"]);
                PendingEnd::Lockstep(end.map_err(|e| cleanup(e.into()))?)
            }
        };
        cmd.arg("-serial")
            .arg(format!("file:{}", dir.join("poll.log").display()))
            .arg("-kernel")
            .arg(&firmware);
        match (cfg.transport, cfg.icount) {
            // Emulated time is instructions, and an idle core jumps to its next timer instead
            // of waiting for the host's clock: nothing of the host's speed remains.
            (Transport::Lockstep, _) => {
                cmd.args(["-icount", "shift=0,sleep=off"]);
            }
            (Transport::Uart | Transport::Serial, true) => {
                cmd.args(["-icount", "shift=0"]);
            }
            (Transport::Uart | Transport::Serial, false) => {}
        }
        if cfg.slot_blob.is_some()
            || cfg.bench_steps > 0
            || cfg.transport == Transport::Lockstep
            || cfg.zones.is_some()
        {
            let img = dir.join("slot.bin");
            let image = slot_image_with_zones(
                cfg.slot_blob.unwrap_or(&[]),
                cfg.bench_steps,
                cfg.transport,
                cfg.zones,
            );
            std::fs::write(&img, image).map_err(|e| cleanup(RunError::io(&img, e)))?;
            cmd.arg("-device").arg(format!(
                "loader,file={},addr={:#x}",
                img.display(),
                cfg.board.blob_slot().0
            ));
        }
        cmd.stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        let mut child = match cmd.spawn() {
            Ok(c) => c,
            Err(e) => {
                let _ = std::fs::remove_dir_all(&dir);
                return Err(RunError::io(cfg.qemu, e));
            }
        };
        let console = Arc::new(Mutex::new(String::new()));
        let pipes: Vec<Box<dyn Read + Send>> = [
            child
                .stdout
                .take()
                .map(|p| Box::new(p) as Box<dyn Read + Send>),
            child
                .stderr
                .take()
                .map(|p| Box::new(p) as Box<dyn Read + Send>),
        ]
        .into_iter()
        .flatten()
        .collect();
        for mut pipe in pipes {
            let console = Arc::clone(&console);
            std::thread::spawn(move || {
                let mut buf = [0u8; 4096];
                while let Ok(n) = pipe.read(&mut buf) {
                    if n == 0 {
                        break;
                    }
                    if let Ok(mut c) = console.lock() {
                        c.push_str(&String::from_utf8_lossy(&buf[..n]));
                    }
                }
            });
        }
        // From here on, dropping `process` kills QEMU on any error.
        let mut process = Process {
            child,
            dir,
            console,
        };
        let end = match pending {
            PendingEnd::Uart(listener) => {
                let stream = process.accept(&listener)?;
                HostEnd::Stream(Box::new(Tcp::new(stream).map_err(HilError::Transport)?))
            }
            PendingEnd::Serial => HostEnd::Stream(Box::new(process.open_pty(cfg.baud)?)),
            PendingEnd::Lockstep(lockstep) => HostEnd::Lockstep(lockstep),
        };
        Ok((Qemu { process }, end))
    }

    /// Semihosting output and QEMU's own messages so far.
    pub fn console(&self) -> String {
        self.process.console()
    }

    /// The exit status, if QEMU has exited (the firmware exits only on a panic or fault).
    pub fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.process.exited()
    }

    /// Waits up to `timeout` for QEMU to exit by itself; its status if it did.
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Some(s) = self.exited() {
                // Let the console threads take the last output.
                std::thread::sleep(Duration::from_millis(100));
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        None
    }

    /// The poll log written so far, QEMU still running (its last record may be cut short).
    pub fn poll_log(&self) -> Vec<u8> {
        std::fs::read(self.process.dir.join("poll.log")).unwrap_or_default()
    }

    /// The poll log from byte `offset` on, as written so far (its last record may be cut).
    pub fn poll_log_since(&self, offset: u64) -> Vec<u8> {
        use std::io::{Seek, SeekFrom};
        let mut bytes = Vec::new();
        if let Ok(mut f) = std::fs::File::open(self.process.dir.join("poll.log")) {
            if f.seek(SeekFrom::Start(offset)).is_ok() {
                let _ = f.read_to_end(&mut bytes);
            }
        }
        bytes
    }

    /// Kills QEMU and returns the poll log it wrote.
    pub fn stop(&mut self) -> Vec<u8> {
        let _ = self.process.child.kill();
        let _ = self.process.child.wait();
        std::fs::read(self.process.dir.join("poll.log")).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pty_is_uart0s_line_and_no_other() {
        let console = "char device redirected to /dev/pts/7 (label serial1)\n\
                       char device redirected to /dev/pts/4 (label serial0)\n";
        assert_eq!(pty_of(console), Some(PathBuf::from("/dev/pts/4")));
        assert_eq!(
            pty_of("char device redirected to /dev/pts/7 (label serial1)"),
            None
        );
        assert_eq!(pty_of(""), None);
    }
}
