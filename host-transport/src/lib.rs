//! The byte pipes under the host end of the link (`firmware_bridge::host::LinkHost` makes the
//! bytes, [`Transport`] carries them): a TCP socket ([`Tcp`], QEMU's UART as `hil` runs it
//! today) and a serial port ([`Serial`], through the `serialport` crate: a robot's
//! `/dev/ttyACM0`, or QEMU's `-serial pty`, which takes the same code).
//!
//! A transport only reads with a timeout, writes, and says its name; what the bytes mean is
//! the link's. A device that goes away (a USB adapter pulled, QEMU's pty closed) is
//! [`TransportError::Gone`], named, not a silent end of input.

mod error;
mod serial;
mod tcp;

use std::time::Duration;

pub use error::TransportError;
pub use serial::{Serial, BAUD_TOLERANCE};
pub use tcp::Tcp;

/// One end of a byte pipe to the controller.
pub trait Transport: Send {
    /// What the pipe is, for messages: `serial /dev/pts/3 at 921600 baud`, `tcp 127.0.0.1:4000`.
    fn name(&self) -> &str;

    /// Reads what has come, waiting up to `timeout` for the first byte: the count read, 0 if
    /// nothing came in time. The far end closing or the device going away is an error.
    fn read_timeout(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError>;

    /// Writes every byte of `bytes`.
    fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError>;

    /// A second handle on the same pipe, so that one thread can read while another writes.
    fn try_clone(&self) -> Result<Box<dyn Transport>, TransportError>;
}
