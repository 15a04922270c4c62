//! The deepest stack actually used: every free word below the stack pointer is painted at
//! boot, and the high-water mark is where the paint was last overwritten.

use core::ptr::{read_volatile, write_volatile};

const PAINT: u32 = 0x5AFE_C0DE;
/// Left alone below the stack pointer while painting (the painter's own frame).
const GUARD_BYTES: usize = 256;
/// Only the top of RAM is painted and scanned, so neither costs much on a 4 MiB RAM; a stack
/// deeper than this reads as exactly this deep.
const WINDOW_BYTES: usize = 256 * 1024;

extern "C" {
    /// End of .bss (cortex-m-rt): the stack may grow down to here.
    static mut __sheap: u32;
    /// Initial stack pointer (cortex-m-rt): top of RAM.
    static _stack_start: u32;
}

pub struct StackMeter {
    bottom: usize,
    top: usize,
}

impl StackMeter {
    /// Paints the free stack. Call once, early, from `main`.
    pub fn paint() -> Self {
        let heap = core::ptr::addr_of_mut!(__sheap) as usize;
        let top = core::ptr::addr_of!(_stack_start) as usize;
        let bottom = heap.max(top.saturating_sub(WINDOW_BYTES));
        let sp = cortex_m::register::msp::read() as usize;
        let end = sp.saturating_sub(GUARD_BYTES) & !3;
        let mut p = bottom;
        while p < end {
            // SAFETY: [bottom, sp - GUARD), bottom >= __sheap, is RAM between the end of .bss and the live
            // stack: nothing else uses it (no heap), and the guard keeps this frame intact.
            unsafe { write_volatile(p as *mut u32, PAINT) };
            p += 4;
        }
        StackMeter { bottom, top }
    }

    /// Bytes of stack that are measured (the stack may grow further, down to .bss).
    pub fn capacity(&self) -> usize {
        self.top - self.bottom
    }

    /// Deepest stack use so far, in bytes.
    pub fn high_water(&self) -> usize {
        let mut p = self.bottom;
        while p < self.top {
            // SAFETY: reads words of the stack region painted above (aligned, in RAM).
            if unsafe { read_volatile(p as *const u32) } != PAINT {
                break;
            }
            p += 4;
        }
        self.top - p
    }
}
