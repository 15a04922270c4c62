//! Time from SysTick: a 1 kHz interrupt counts milliseconds, and the counter's current value
//! gives the fraction, so `now_ns` resolves one core clock (used for the cost of a step; under
//! QEMU's `-icount shift=0` one virtual nanosecond is one emulated instruction). Each tick
//! also pends PendSV, where the control rounds run (session.rs), below SysTick and above the
//! thread-mode policy step.

use core::sync::atomic::{AtomicU32, Ordering};

use cortex_m::peripheral::syst::SystClkSource;
use cortex_m::peripheral::{SCB, SYST};
use cortex_m_rt::exception;

static MILLIS: AtomicU32 = AtomicU32::new(0);

pub struct Clock {
    syst: SYST,
    reload: u32,
    ns_per_tick_x16: u32,
}

/// SysTick's full 24-bit range, for [`Clock::free_running`].
const FULL_RANGE: u32 = 0x00FF_FFFF;

impl Clock {
    pub fn start(mut syst: SYST, core_hz: u32) -> Self {
        let reload = core_hz / 1000 - 1;
        syst.set_clock_source(SystClkSource::Core);
        syst.set_reload(reload);
        syst.clear_current();
        syst.enable_interrupt();
        syst.enable_counter();
        Clock {
            syst,
            reload,
            ns_per_tick_x16: (16_000_000_000u64 / u64::from(core_hz)) as u32,
        }
    }

    /// Stops the millisecond tick and lets SysTick count down its whole 24-bit range: one
    /// register then times an interval exactly (to a core clock), with no interrupt racing
    /// the read. For the benchmark, which needs no clock otherwise; intervals must stay below
    /// 2^24 core clocks (0.67 s on the AN500, 0.52 s on the AN547).
    pub fn free_running(&mut self) {
        self.syst.disable_interrupt();
        self.syst.set_reload(FULL_RANGE);
        self.syst.clear_current();
    }

    /// The free-running count (it counts down).
    pub fn ticks(&self) -> u32 {
        SYST::get_current()
    }

    /// Nanoseconds between two [`Self::ticks`] readings, `earlier` first.
    pub fn ticks_to_ns(&self, earlier: u32, later: u32) -> u64 {
        let ticks = earlier.wrapping_sub(later) & FULL_RANGE;
        u64::from(ticks) * u64::from(self.ns_per_tick_x16) / 16
    }

    pub fn now_ms(&self) -> u32 {
        self.timebase().now_ms()
    }

    /// The clock's reading side, which every context may hold (it owns no peripheral).
    pub fn timebase(&self) -> Timebase {
        Timebase {
            reload: self.reload,
            ns_per_tick_x16: self.ns_per_tick_x16,
        }
    }
}

/// Reads the millisecond tick and SysTick's count (a static register read): what the rounds
/// in PendSV and the step in thread mode both read.
#[derive(Clone, Copy)]
pub struct Timebase {
    reload: u32,
    ns_per_tick_x16: u32,
}

impl Timebase {
    pub fn now_ms(&self) -> u32 {
        MILLIS.load(Ordering::Relaxed)
    }

    /// Nanoseconds since start, to one SysTick count.
    pub fn now_ns(&self) -> u64 {
        loop {
            let ms = MILLIS.load(Ordering::Acquire);
            let current = SYST::get_current();
            // A wrap between the reads shows as a changed count or a pending SysTick (reading
            // COUNTFLAG would clear it, so the pending bit is what is looked at).
            if MILLIS.load(Ordering::Acquire) == ms && !SCB::is_pendst_pending() {
                let elapsed = u64::from(self.reload - current.min(self.reload));
                return u64::from(ms) * 1_000_000 + elapsed * u64::from(self.ns_per_tick_x16) / 16;
            }
        }
    }
}

#[exception]
fn SysTick() {
    MILLIS.fetch_add(1, Ordering::Release);
    // The round of this millisecond runs in PendSV, which SysTick preempts: a round longer
    // than a tick never loses one.
    SCB::set_pendsv();
}
