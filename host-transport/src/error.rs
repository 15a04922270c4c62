//! What a transport fails with. Each message names the pipe (the device path or the socket).

use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// Nothing at the path, or a device the system has no driver for.
    #[error("serial port {}: no such device (is it plugged in? `ls /dev/ttyACM* /dev/ttyUSB*`)", .path.display())]
    NoDevice { path: PathBuf },
    /// The port would not take the rate, or took another (outside [`crate::BAUD_TOLERANCE`]).
    #[error("serial port {}: the port refuses {baud} baud{}", .path.display(), .got.map(|g| format!(" (it runs at {g})")).unwrap_or_default())]
    BaudRefused {
        path: PathBuf,
        baud: u32,
        got: Option<u32>,
    },
    /// Anything else opening or setting up the port (permissions, a port in use).
    #[error("serial port {}: {description}", .path.display())]
    Open { path: PathBuf, description: String },
    /// The device went away mid-session: a USB adapter unplugged, a pseudo-terminal's
    /// controlling side (QEMU) closed it.
    #[error("{name}: the device went away ({detail})")]
    Gone { name: String, detail: String },
    /// The far end closed the connection (a socket's end of input).
    #[error("{name}: the far end closed the connection")]
    Closed { name: String },
    /// Any other failure reading or writing.
    #[error("{name}: {op}: {source}")]
    Io {
        name: String,
        op: &'static str,
        #[source]
        source: std::io::Error,
    },
}
