//! The faults raised but not yet sent up the link. A poll can raise several (a refused Hello,
//! then a dropped frame, then a stale source), while `Poll::fault` holds only the latest; the
//! queue keeps them in order for the uplink, bounded: when full, the oldest gives way and is
//! counted, because the newest says most about the state the robot is in now.

use heapless::Deque;

use crate::wire::FaultCode;

/// Faults the controller keeps for the uplink.
pub const FAULT_QUEUE: usize = 8;

/// A bounded FIFO of faults that overwrites its oldest entry when full (`N >= 1`).
#[derive(Clone, Debug, Default)]
pub struct FaultQueue<const N: usize> {
    queue: Deque<FaultCode, N>,
    lost: u32,
}

impl<const N: usize> FaultQueue<N> {
    pub const fn new() -> Self {
        FaultQueue {
            queue: Deque::new(),
            lost: 0,
        }
    }

    pub fn push(&mut self, fault: FaultCode) {
        if self.queue.is_full() {
            self.queue.pop_front();
            self.lost = self.lost.wrapping_add(1);
        }
        // There is room now (heapless refuses N = 0 at compile time); counted all the same.
        if self.queue.push_back(fault).is_err() {
            self.lost = self.lost.wrapping_add(1);
        }
    }

    /// The oldest fault not yet taken.
    pub fn pop(&mut self) -> Option<FaultCode> {
        self.queue.pop_front()
    }

    pub fn len(&self) -> usize {
        self.queue.len()
    }

    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }

    /// Faults overwritten before they were taken (wrapping).
    pub fn lost(&self) -> u32 {
        self.lost
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stale(source: u16) -> FaultCode {
        FaultCode::SourceStale { source }
    }

    #[test]
    fn keeps_order_and_overwrites_the_oldest() {
        let mut q = FaultQueue::<3>::new();
        for s in 1..=5 {
            q.push(stale(s));
        }
        assert_eq!(q.len(), 3);
        assert_eq!(q.lost(), 2);
        assert_eq!(q.pop(), Some(stale(3)));
        assert_eq!(q.pop(), Some(stale(4)));
        q.push(stale(6));
        assert_eq!(q.pop(), Some(stale(5)));
        assert_eq!(q.pop(), Some(stale(6)));
        assert_eq!(q.pop(), None);
        assert_eq!(q.lost(), 2);
    }
}
