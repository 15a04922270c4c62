//! Ending the run on an error the firmware cannot go on from: a message on the semihosting
//! console, then QEMU's exit with a failure. A module of its own (not main.rs) so that the
//! modules main.rs starts (the lockstep link, the model updates) can stop the run without
//! naming main.rs back.

use core::fmt::Display;

use cortex_m_semihosting::{debug, hprintln};

/// Stops the run: `why` on the console, then [`exit_failure`].
pub fn fail(why: &str) -> ! {
    hprintln!("firmware error: {}", why);
    exit_failure()
}

/// Stops the run on an error value: `what: e` on the console (the lockstep link's errors).
pub fn fail_with(what: &str, e: impl Display) -> ! {
    hprintln!("firmware error: {}: {}", what, e);
    exit_failure()
}

/// Ends the QEMU run with a non-zero status (semihosting); without a debugger, halts.
pub fn exit_failure() -> ! {
    debug::exit(debug::EXIT_FAILURE);
    cortex_m::interrupt::disable();
    loop {
        cortex_m::asm::wfi();
    }
}
