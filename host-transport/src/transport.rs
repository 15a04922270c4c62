//! The one trait every pipe implements: all the host end of the link needs of one.

use std::time::Duration;

use crate::error::TransportError;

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
