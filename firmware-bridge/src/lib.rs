//! # firmware-bridge
//!
//! What runs on the robot's safety controller around policy-core: the link from the host
//! (postcard messages, CRC-32, COBS framing, sequence numbers, a schema handshake), the
//! streaming of ViT feature chunks straight into policy-core's projector, and the safety
//! supervisor every wheel command passes through (watchdog, velocity and acceleration limits,
//! lidar zones). `#![no_std]`, no allocation, fixed capacities, no panics on any input, and
//! time is always passed in by the caller.
//!
//! - [`wire`]: packet accessor and validated messages (no state).
//! - [`framing`], [`crc`]: COBS and the frame check.
//! - [`identity`]: a model's id, the SHA-256 of its blob, carried in the Hello.
//! - [`link`]: handshake and sequence numbers; [`reassembly`]: which chunks make a frame;
//!   [`parts`]: which parts make a bottleneck, with [`fec`]'s erasure code restoring lost ones.
//! - [`supervisor`]: watchdog, limiter, lidar zones.
//! - [`decision`]: the decision clock (when the policy steps, on which observation).
//! - [`control`]: the control-loop step tying them to policy-core; [`fault_queue`]: faults
//!   waiting for the uplink.
//! - [`encoder`]: the sending side, used by the controller's uplink and by the host.
//! - `auth` (feature `auth-link`): a pre-shared key and a per-packet tag on the downlink.
//! - `signed_blob` (feature `signed-blobs`): Ed25519 signature check of a blob at boot.
//! - [`slots`]: two model slots and the trusted record (A/B copies); `update` (feature
//!   `signed-blobs`): a signed, chunked, parity-confirmed model update into them.
//! - `host` (feature `std`, host computers only): the host end of the link and a reader of
//!   recorded downlink logs, both built on the controller's own code.
#![no_std]
#![forbid(unsafe_code)]

#[cfg(any(test, feature = "std"))]
extern crate std;

#[macro_use]
#[allow(unused_macros)]
mod log;

#[cfg(feature = "auth-link")]
pub mod auth;
pub mod control;
pub mod crc;
pub mod decision;
pub mod encoder;
pub mod fault_queue;
pub mod fec;
pub mod framing;
#[cfg(feature = "std")]
pub mod host;
pub mod identity;
pub mod link;
pub mod parts;
pub mod reassembly;
#[cfg(feature = "signed-blobs")]
pub mod signed_blob;
pub mod slots;
pub mod supervisor;
pub mod time;
#[cfg(feature = "signed-blobs")]
pub mod update;
mod update_inbox;
pub mod wire;

pub use control::{Controller, Decision, Mode, Poll, StepJob, UpdateMsg, Workspace};
pub use decision::DecisionConfig;
pub use encoder::{Encoder, HostEncoder};
pub use identity::ModelId;
pub use supervisor::{Faults, SupervisorConfig};
pub use time::{Duration, Instant};
