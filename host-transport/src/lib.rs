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
mod transport;

pub use error::TransportError;
pub use serial::{Serial, BAUD_TOLERANCE};
pub use tcp::Tcp;
pub use transport::Transport;
