//! Seeded data for navpolicy's tests and benchmarks: a splitmix64 [`Rng`], random blobs of a
//! given shape ([`random_blob`]), random frames ([`random_frame`]), and a link
//! [`FaultInjector`].
//!
//! The same seed gives the same bytes on every machine: expected values and proptest
//! regressions in the tests were recorded against these streams, so changing how a value is
//! drawn (even the order of two draws) invalidates them.

mod fault_injector;
mod model;
mod rng;

pub use fault_injector::{FaultInjector, FaultRates, Injected};
pub use model::{random_blob, random_frame, small_agent, Init, PAPER_ACTIONS, STOP_ACTION};
pub use rng::Rng;
