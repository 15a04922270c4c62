//! The host end of the link (feature `std`): what a host computer sends to the controller and
//! reads back, and a reader of recorded downlink logs. It is the only one: `policy-tools hil`
//! (to the firmware under QEMU) and the simulation (`sim::deployed`, through link-model's
//! faulty wire) both send with it. Everything here is built on the code the
//! controller itself runs ([`crate::encoder`], [`crate::link::Receiver`],
//! [`crate::reassembly::Reassembly`]), so the two ends cannot drift apart. It allocates, which
//! is why it is behind a feature the controller never enables.
//!
//! - [`LinkHost`]: numbers, encodes and frames downlink messages; each call returns the bytes
//!   to write to the UART/SPI.
//! - [`UpdateSender`]: a model update's packets, paced by the controller's reports (schema 8).
//! - [`UplinkReader`]: unframes and parses what the controller sends back.
//! - [`BridgeLog`]: replays a recorded downlink byte stream through the controller's receiver
//!   and chunk reassembly, and returns the frames the controller would have stepped on.

mod bridge_log;
mod link_host;
mod update_sender;
mod uplink;

pub use bridge_log::{BridgeLog, DroppedFrame, LoggedFrame};
pub use link_host::LinkHost;
pub use update_sender::{UpdateOutcome, UpdateSender};
pub use uplink::UplinkReader;
