//! # link-model
//!
//! A model of the link between the host and the controller, for the simulation and the tests:
//! per-packet faults at set rates ([`FaultRates`], `--link-faults`), thrown by a seeded
//! [`FaultInjector`] in the manner of smoltcp's, the physical [`Line`] under them (baud rate,
//! bit errors, Gilbert-Elliott bursts; `--link`), and the [`Wire`] the simulation's host end
//! sends through. Nothing here knows the wire format: packets are byte strings, so a fault
//! means the same to every message.

mod injector;
mod line;
mod rates;
mod wire;

pub use injector::{FaultInjector, Injected};
pub use line::{Bursts, Line, LineError, LineSpec, BITS_PER_BYTE};
pub use rates::{FaultRates, RatesError};
pub use wire::Wire;
