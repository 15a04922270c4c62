//! A TCP socket: QEMU's UART with `-serial tcp:...` (hil's `--link uart`).

use std::io::{ErrorKind, Read, Write};
use std::net::TcpStream;
use std::time::Duration;

use crate::error::TransportError;
use crate::transport::Transport;

pub struct Tcp {
    stream: TcpStream,
    name: String,
}

impl Tcp {
    /// Takes a connected stream (Nagle off: a packet goes out when written, not batched).
    pub fn new(stream: TcpStream) -> Result<Self, TransportError> {
        let name = match stream.peer_addr() {
            Ok(a) => format!("tcp {a}"),
            Err(_) => "tcp".to_string(),
        };
        let io = |op, source| TransportError::Io {
            name: name.clone(),
            op,
            source,
        };
        stream.set_nodelay(true).map_err(|e| io("set_nodelay", e))?;
        Ok(Tcp { stream, name })
    }

    fn io(&self, op: &'static str, source: std::io::Error) -> TransportError {
        TransportError::Io {
            name: self.name.clone(),
            op,
            source,
        }
    }
}

impl Transport for Tcp {
    fn name(&self) -> &str {
        &self.name
    }

    fn read_timeout(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize, TransportError> {
        // A zero timeout would mean "block forever" to the socket.
        let timeout = timeout.max(Duration::from_millis(1));
        self.stream
            .set_read_timeout(Some(timeout))
            .map_err(|e| self.io("set_read_timeout", e))?;
        match self.stream.read(buf) {
            Ok(0) if !buf.is_empty() => Err(TransportError::Closed {
                name: self.name.clone(),
            }),
            Ok(n) => Ok(n),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => Ok(0),
            Err(e) if e.kind() == ErrorKind::Interrupted => Ok(0),
            Err(e) if e.kind() == ErrorKind::ConnectionReset => Err(TransportError::Closed {
                name: self.name.clone(),
            }),
            Err(e) => Err(self.io("read", e)),
        }
    }

    fn write_all(&mut self, bytes: &[u8]) -> Result<(), TransportError> {
        self.stream.write_all(bytes).map_err(|e| match e.kind() {
            ErrorKind::BrokenPipe | ErrorKind::ConnectionReset => TransportError::Closed {
                name: self.name.clone(),
            },
            _ => self.io("write", e),
        })
    }

    fn try_clone(&self) -> Result<Box<dyn Transport>, TransportError> {
        let stream = self.stream.try_clone().map_err(|e| self.io("clone", e))?;
        Ok(Box::new(Tcp {
            stream,
            name: self.name.clone(),
        }))
    }
}

#[cfg(test)]
mod tests {
    use std::net::TcpListener;

    use super::*;
    use crate::transport::tests::nothing_then;

    #[test]
    fn bytes_cross_a_timeout_reads_nothing_and_a_closed_end_is_named() {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let mut a = Tcp::new(TcpStream::connect(addr).unwrap()).unwrap();
        let (b, _) = listener.accept().unwrap();
        let mut b = Tcp::new(b).unwrap();
        assert!(a.name().starts_with("tcp 127.0.0.1:"), "{}", a.name());
        nothing_then(&mut b, || a.write_all(b"navpolicy").unwrap(), b"navpolicy");
        let mut buf = [0u8; 16];
        drop(a);
        let e = b
            .read_timeout(&mut buf, Duration::from_secs(5))
            .unwrap_err();
        assert!(matches!(e, TransportError::Closed { .. }), "{e}");
        assert!(e.to_string().contains("closed the connection"), "{e}");
    }
}
