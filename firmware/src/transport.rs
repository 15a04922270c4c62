//! The link to the host as the control loop sees it: the bytes that arrived by the start of a
//! round, consumed as the controller takes them, and uplink bytes out. Two transports: the
//! CMSDK UART (rx.rs), a serial line as on a robot, and the lockstep link over semihosting
//! FIFOs (lockstep.rs), for QEMU runs whose timeline must not depend on the host's speed. The
//! loader slot's header picks one at boot (blob_source.rs); the same image runs either.

pub trait Transport {
    /// Starts the round at `ms`: takes in what arrived by then. Nothing else arrives until the
    /// next call, so how a round's polls split its bytes depends on those bytes alone.
    fn fill(&mut self, ms: u32);
    /// Bytes received and not yet consumed, in order.
    fn pending(&self) -> &[u8];
    /// Drops the first `n` pending bytes (all of them if fewer are pending).
    fn consume(&mut self, n: usize);
    /// Sends framed uplink packets.
    fn write(&mut self, bytes: &[u8]);
}
