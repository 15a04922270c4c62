//! A CPU-feature answer cached after the first question: run-time detection reads cpuid,
//! cheap but not free on every kernel call of every step.

use core::sync::atomic::{AtomicU8, Ordering};

const UNKNOWN: u8 = 0;
const YES: u8 = 1;
const NO: u8 = 2;

pub(super) struct Detected(AtomicU8);

impl Detected {
    pub(super) const fn new() -> Self {
        Detected(AtomicU8::new(UNKNOWN))
    }

    /// `detect()`'s answer, asked once (two threads racing both ask; they agree).
    pub(super) fn get(&self, detect: fn() -> bool) -> bool {
        match self.0.load(Ordering::Relaxed) {
            YES => true,
            NO => false,
            _ => {
                let yes = detect();
                self.0.store(if yes { YES } else { NO }, Ordering::Relaxed);
                yes
            }
        }
    }
}
