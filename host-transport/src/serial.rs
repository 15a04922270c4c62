//! A serial port through the `serialport` crate: 8N1, no flow control, raw. A robot's
//! `/dev/ttyACM0` and QEMU's `-serial pty` (`/dev/pts/N`) take the same code.

use std::io::{ErrorKind, Read, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

use serialport::{SerialPort, TTYPort};

use crate::error::TransportError;
use crate::transport::Transport;

/// How far the rate a port reports may be from the one asked for (a USB adapter's divider
/// rounds; UARTs tolerate ~2 % between the two ends, so each may be off by half of that).
pub const BAUD_TOLERANCE: f64 = 0.01;

pub struct Serial {
    port: TTYPort,
    name: String,
}

impl Serial {
    /// Opens `path` at `baud`, exclusively (a second host on the same line would interleave
    /// packets). `write_timeout` bounds a write the far end does not drain.
    pub fn open(path: &Path, baud: u32, write_timeout: Duration) -> Result<Self, TransportError> {
        let refused = |got| TransportError::BaudRefused {
            path: path.to_path_buf(),
            baud,
            got,
        };
        // 0 is not a rate: POSIX takes B0 to mean "hang up the line".
        if baud == 0 {
            return Err(refused(None));
        }
        if !path.exists() {
            return Err(TransportError::NoDevice {
                path: path.to_path_buf(),
            });
        }
        let open = serialport::new(path.to_string_lossy(), baud)
            .timeout(write_timeout)
            .open_native();
        let port = match open {
            Ok(p) => p,
            Err(e) => return Err(open_error(path, baud, e)),
        };
        // The driver may take the request and set another rate: read back what it runs at.
        // (A pseudo-terminal has no line and keeps whatever it is told.)
        if let Ok(got) = port.baud_rate() {
            let off = (f64::from(got) - f64::from(baud)).abs() / f64::from(baud);
            if off > BAUD_TOLERANCE {
                return Err(refused(Some(got)));
            }
        }
        Ok(Serial {
            port,
            name: format!("serial {} at {baud} baud", path.display()),
        })
    }

    fn gone(&self, detail: impl std::fmt::Display) -> TransportError {
        TransportError::Gone {
            name: self.name.clone(),
            detail: detail.to_string(),
        }
    }
}

/// What `serialport` said opening `path`, as one of ours.
fn open_error(path: &Path, baud: u32, e: serialport::Error) -> TransportError {
    let path_buf = PathBuf::from(path);
    let description = e.description.clone();
    match e.kind {
        serialport::ErrorKind::NoDevice | serialport::ErrorKind::Io(ErrorKind::NotFound) => {
            TransportError::NoDevice { path: path_buf }
        }
        // The termios call that sets the rate is the one that says EINVAL to a rate the driver
        // has no divider for.
        _ if description.contains("Invalid argument") => TransportError::BaudRefused {
            path: path_buf,
            baud,
            got: None,
        },
        _ if description.contains("No such device") => TransportError::NoDevice { path: path_buf },
        _ => TransportError::Open {
            path: path_buf,
            description,
        },
    }
}

/// Whether a read or write error means the device is no longer there: the pseudo-terminal's
/// other side closed (EIO, a hang-up), a USB adapter removed (ENXIO, ENODEV).
fn is_gone(e: &std::io::Error) -> bool {
    matches!(e.kind(), ErrorKind::BrokenPipe | ErrorKind::NotFound)
        || matches!(
            e.raw_os_error(),
            Some(libc_errno::EIO | libc_errno::ENXIO | libc_errno::ENODEV)
        )
        // `serialport` passes nix's description, not the errno.
        || ["I/O error", "Input/output error", "No such device", "Broken pipe"]
            .iter()
            .any(|m| e.to_string().contains(m))
}

/// The errno values of a device gone (Linux's numbers, which `serialport` passes through).
mod libc_errno {
    pub const EIO: i32 = 5;
    pub const ENXIO: i32 = 6;
    pub const ENODEV: i32 = 19;
}

impl Transport for Serial {
    fn name(&self) -> &str {
        &self.name
    }

    fn read_timeout(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
        let write_timeout = self.port.timeout();
        self.port.set_timeout(timeout).map_err(|e| self.gone(e))?;
        let r = self.port.read(buf);
        let _ = self.port.set_timeout(write_timeout);
        match r {
            // A tty at end of input: its other side hung up.
            Ok(0) if !buf.is_empty() => Err(self.gone("end of input")),
            Ok(n) => Ok(n),
            Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock) => Ok(0),
            Err(e) if e.kind() == ErrorKind::Interrupted => Ok(0),
            Err(e) if is_gone(&e) => Err(self.gone(e)),
            Err(e) => Err(TransportError::Io {
                name: self.name.clone(),
                op: "read",
                source: e,
            }),
        }
    }

    fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        self.port.write_all(bytes).map_err(|e| {
            if is_gone(&e) {
                self.gone(e)
            } else {
                TransportError::Io {
                    name: self.name.clone(),
                    op: "write",
                    source: e,
                }
            }
        })
    }

    fn try_clone(&self) -> Result<Box<dyn Transport>, TransportError> {
        let port = self.port.try_clone_native().map_err(|e| self.gone(e))?;
        Ok(Box::new(Serial {
            port,
            name: self.name.clone(),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::tests::nothing_then;

    #[test]
    fn a_path_with_nothing_there_is_no_device() {
        let e = Serial::open(
            Path::new("/dev/navpolicy-no-such-tty"),
            115_200,
            Duration::from_secs(1),
        )
        .err()
        .unwrap();
        assert!(matches!(e, TransportError::NoDevice { .. }), "{e}");
        assert!(e.to_string().contains("/dev/navpolicy-no-such-tty"), "{e}");
    }

    #[test]
    fn zero_baud_is_refused_by_name() {
        let e = Serial::open(Path::new("/dev/null"), 0, Duration::from_secs(1))
            .err()
            .unwrap();
        assert!(
            matches!(e, TransportError::BaudRefused { baud: 0, .. }),
            "{e}"
        );
    }

    #[test]
    fn a_file_that_is_no_tty_does_not_open() {
        let e = Serial::open(Path::new("/dev/null"), 115_200, Duration::from_secs(1))
            .err()
            .unwrap();
        assert!(e.to_string().contains("/dev/null"), "{e}");
    }

    /// Bytes both ways over a pseudo-terminal pair, the far end's close is the device gone.
    #[test]
    fn a_pty_carries_bytes_and_its_close_is_the_device_gone() {
        let (mut master, slave) = TTYPort::pair().unwrap();
        let path = PathBuf::from(slave.name().unwrap());
        let mut port = Serial::open(&path, 921_600, Duration::from_secs(1)).unwrap();
        assert!(port.name().contains("921600 baud"), "{}", port.name());
        nothing_then(
            &mut port,
            || master.write_all(b"uplink").unwrap(),
            b"uplink",
        );
        port.write_all(b"downlink").unwrap();
        let mut back = [0u8; 8];
        master.read_exact(&mut back).unwrap();
        assert_eq!(&back, b"downlink");
        drop(slave);
        drop(master);
        let mut buf = [0u8; 32];
        let e = port
            .read_timeout(&mut buf, Duration::from_secs(5))
            .unwrap_err();
        assert!(matches!(e, TransportError::Gone { .. }), "{e}");
        assert!(e.to_string().contains("went away"), "{e}");
    }
}
