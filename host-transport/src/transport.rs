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

/// What the transports' tests share.
#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Checks that nothing has come on `t` yet, has the peer `send`, then reads until
    /// `expected` has come (each read waiting up to 5 s) and checks it is what came.
    pub fn nothing_then(t: &mut dyn Transport, send: impl FnOnce(), expected: &[u8]) {
        let mut buf = [0u8; 32];
        assert_eq!(
            t.read_timeout(&mut buf, Duration::from_millis(20)).unwrap(),
            0
        );
        send();
        let mut got = Vec::new();
        while got.len() < expected.len() {
            let n = t.read_timeout(&mut buf, Duration::from_secs(5)).unwrap();
            assert!(n > 0, "nothing within 5 s");
            got.extend_from_slice(&buf[..n]);
        }
        assert_eq!(got, expected);
    }
}
