//! The receiving half of the host end: what the controller sends back.

use std::boxed::Box;
use std::vec::Vec;

use crate::control::UPLINK_FRAMED;
use crate::encoder::parse_uplink;
use crate::framing::{Accumulator, Fed};
use crate::link::LinkError;
use crate::wire::Uplink;

/// Unframes and parses the controller's uplink (commands, status, faults) from a byte stream
/// that may arrive in pieces. The uplink has its own sequence numbers; they are reported, not
/// checked.
pub struct UplinkReader {
    acc: Box<Accumulator<UPLINK_FRAMED>>,
}

impl Default for UplinkReader {
    fn default() -> Self {
        Self::new()
    }
}

impl UplinkReader {
    pub fn new() -> Self {
        UplinkReader {
            acc: Box::default(),
        }
    }

    /// Feeds received bytes; returns each packet they complete, in order: `(seq, message)`,
    /// or why the packet was unusable (framing, CRC, a message that does not parse).
    pub fn read(&mut self, mut bytes: &[u8]) -> Vec<Result<(u32, Uplink), LinkError>> {
        let mut out = Vec::new();
        while !bytes.is_empty() {
            let (used, fed) = self.acc.feed(bytes);
            bytes = bytes.get(used..).unwrap_or(&[]);
            match fed {
                Fed::Pending => {}
                Fed::Error(e) => out.push(Err(LinkError::Framing(e))),
                Fed::Frame => {
                    let packet = self.acc.frame().unwrap_or(&[]);
                    out.push(parse_uplink(packet).map_err(LinkError::Wire));
                }
            }
        }
        out
    }
}
