//! # seeded
//!
//! Seeded random streams: a splitmix64 [`Rng`] (the simulation's worlds, noise and episodes,
//! the link model's fault dice), and valid random blobs ([`random_blob`]) and frames
//! ([`random_frame`]) of any config, up to the paper's sizes, for `policy-tools bench`,
//! `hil --paper` and the tests.
//!
//! The same seed gives the same bytes on every machine: expected values, proptest regressions
//! and committed evaluation figures were recorded against these streams, so changing how a
//! value is drawn (even the order of two draws) invalidates them. `test-support/tests/streams.rs`
//! pins them.

mod model;
mod rng;

pub use model::{random_blob, random_frame, Init, PAPER_ACTIONS, STOP_ACTION};
pub use rng::Rng;
