//! navpolicy's safety-controller firmware for a Cortex-M7 (MPS2 AN500) or a Cortex-M55
//! (MPS3 AN547), as QEMU emulates them. At boot it paints the stack, validates the model blob
//! (embedded in flash, or placed in the board's large memory by QEMU's loader), prints its
//! footprint over semihosting, then runs firmware-bridge's `Controller` on the link's bytes
//! (UART0, or the lockstep FIFOs over semihosting when the loader's header asks for them),
//! with SysTick as the clock, answering on the link and logging its rounds on UART1.
//! A blob that fails validation is reported on the link (`Fault::ModelInvalid`) and the
//! firmware never drives. Built with `signed-blobs`, it first checks the blob's Ed25519
//! signature against a compiled-in public key and refuses to run a blob that fails it. Any panic or fault is reported and exits QEMU non-zero.
#![no_std]
#![no_main]

mod bench;
mod blob_source;
mod board;
mod clock;
mod footprint;
mod halt;
mod lockstep;
mod log;
mod rx;
mod session;
#[cfg(feature = "signed-blobs")]
mod signature;
mod stack;
mod transport;
mod uart;
mod update;

use core::panic::PanicInfo;

use cortex_m::peripheral::scb::SystemHandler;
use cortex_m::peripheral::NVIC;
use cortex_m_rt::{entry, exception, ExceptionFrame};
use cortex_m_semihosting::{debug, hprintln};
use firmware_bridge::wire::{blob_error_code, blob_error_name, FaultCode};
use firmware_bridge::SupervisorConfig;
use policy_core::Model;

use blob_source::{Link, Source, UnknownLink};

/// Scratch and hidden state (board.rs sizes it); `main` is its only user.
static mut ARENA: [f32; board::ARENA_F32] = [0.0; board::ARENA_F32];

#[derive(Clone, Copy)]
struct Irq(u16);

// SAFETY: `Irq` only ever holds the board's link-UART interrupt number (board.rs), a valid
// external interrupt of this device.
unsafe impl cortex_m::interrupt::InterruptNumber for Irq {
    fn number(self) -> u16 {
        self.0
    }
}

#[entry]
fn main() -> ! {
    let stack = stack::StackMeter::paint();
    let cp = cortex_m::Peripherals::take().unwrap_or_else(|| halt::fail("peripherals taken"));
    let clock = clock::Clock::start(cp.SYST, board::CORE_HZ);
    log::enable();
    hprintln!("navpolicy firmware on {}", board::NAME);
    match blob_source::link() {
        Ok(Link::Uart) => over_uart(stack, clock),
        Ok(Link::Lockstep) => over_lockstep(stack, clock),
        Err(UnknownLink(word)) => {
            hprintln!(
                "firmware error: the slot header asks for link {} (0 UART0, 1 lockstep)",
                word
            );
            halt::exit_failure()
        }
    }
}

// One function per transport, so that only the one in use takes stack.
#[inline(never)]
fn over_uart(stack: stack::StackMeter, clock: clock::Clock) -> ! {
    // In a static: the rounds (PendSV) own it once the controller runs.
    let link = cortex_m::singleton!(: rx::UartLink = rx::UartLink::enable())
        .unwrap_or_else(|| halt::fail("link taken"));
    // SAFETY: unmasking the link UART's receive interrupt; its handler (DefaultHandler) only
    // moves bytes into a queue behind a critical section.
    unsafe { NVIC::unmask(Irq(board::LINK_RX_IRQ)) };
    hprintln!("link: UART0");
    boot(link, stack, clock)
}

#[inline(never)]
fn over_lockstep(stack: stack::StackMeter, clock: clock::Clock) -> ! {
    let fifos = lockstep::open_fifos().unwrap_or_else(|e| halt::fail_with("lockstep link", e));
    let link = cortex_m::singleton!(: lockstep::LockstepLink = lockstep::LockstepLink::new(fifos))
        .unwrap_or_else(|| halt::fail("link taken"));
    hprintln!("link: lockstep (semihosting FIFOs)");
    boot(link, stack, clock)
}

/// Everything after the transport is chosen: the blob, its checks, then the control loop.
fn boot(link: &'static mut session::Link, stack: stack::StackMeter, mut clock: clock::Clock) -> ! {
    let (source, bytes) = blob_source::select();
    match source {
        Source::Embedded => {
            hprintln!(
                "blob: embedded in flash at {:#010x}, {} bytes",
                bytes.as_ptr() as usize,
                bytes.len()
            );
        }
        Source::External { addr } => {
            hprintln!(
                "blob: external image at {:#010x}, {} bytes",
                addr,
                bytes.len()
            );
        }
    }
    // Signed builds check the signature before parsing anything of the blob, or, once an
    // update's record names the image, its SHA-256 (update.rs); they take model updates.
    #[cfg(feature = "signed-blobs")]
    let (bytes, mut updates) = update::boot(&source, bytes, signature::PUBLIC_KEY, &mut *link);
    #[cfg(not(feature = "signed-blobs"))]
    let updates = update::Updates;
    let model: Model<'static> = match Model::from_bytes(bytes) {
        Ok(m) => m,
        Err(e) => {
            let (code, detail) = blob_error_code(&e);
            hprintln!(
                "blob invalid: {} ({} {}): never driving",
                e,
                blob_error_name(code),
                detail
            );
            session::refuse(FaultCode::ModelInvalid { code, detail }, &clock, &mut *link);
        }
    };
    let req = model.requirements();
    let c = model.config();
    hprintln!(
        "blob ok: checksum {:#010x}, {:?}, P={} E={} H={} layers={}",
        model.checksum(),
        c.projector,
        c.tokens,
        c.embed_dim,
        c.hidden_size,
        c.num_layers
    );
    let s = footprint::sections();
    hprintln!(
        "footprint text={} rodata={} model={} blob={} data={} bss={} scratch={} hidden={} stack_capacity={}",
        s.text, s.rodata, blob_source::embedded_len(), bytes.len(),
        s.data, s.bss, 4 * req.scratch_f32, 4 * req.hidden_f32, stack.capacity()
    );
    // SAFETY: the one place ARENA is touched; `main` never returns, so the borrow is unique.
    let arena: &'static mut [f32] = unsafe { &mut *core::ptr::addr_of_mut!(ARENA) };
    let bench_steps = blob_source::bench_steps();
    if bench_steps > 0 {
        let Some((scratch, rest)) = arena.split_at_mut_checked(req.scratch_f32) else {
            halt::fail("arena too small for the scratch")
        };
        let Some(hidden) = rest.get_mut(..req.hidden_f32) else {
            halt::fail("arena too small for the hidden state")
        };
        bench::run(&model, scratch, hidden, &mut clock, &stack, bench_steps);
        debug::exit(debug::EXIT_SUCCESS);
    }
    // The rounds' scratch and the controller's hidden state; the step's own scratch, hidden
    // state and input (session.rs: the step runs below the rounds, on copies).
    let input_f32 = firmware_bridge::StepJob::input_f32(&model);
    // With updates, a second set of the last three when the arena holds it (update.rs).
    let sizes = [
        req.scratch_f32,
        req.scratch_f32,
        req.hidden_f32,
        req.hidden_f32,
        input_f32,
        req.hidden_f32,
        req.hidden_f32,
        input_f32,
    ];
    let second_set = cfg!(feature = "signed-blobs") && sizes.iter().sum::<usize>() <= arena.len();
    let mut parts = sizes.into_iter();
    let mut rest = arena;
    let mut take = || -> &'static mut [f32] {
        let n = parts.next().unwrap_or(0);
        let Some((part, after)) = core::mem::take(&mut rest).split_at_mut_checked(n) else {
            halt::fail("arena too small for two scratches, two hidden states and a step's input")
        };
        rest = after;
        part
    };
    let (scratch, step_scratch, hidden, step_hidden, input) =
        (take(), take(), take(), take(), take());
    #[cfg(feature = "signed-blobs")]
    let (spare, in_use) = {
        let raw = |p: &mut [f32]| (p.as_mut_ptr(), p.len());
        let spare = second_set.then(|| update::BufferSet {
            hidden: raw(take()),
            step_hidden: raw(take()),
            input: raw(take()),
        });
        let in_use = update::BufferSet {
            hidden: raw(hidden),
            step_hidden: raw(step_hidden),
            input: raw(input),
        };
        (spare, in_use)
    };
    #[cfg(not(feature = "signed-blobs"))]
    let _ = second_set;
    let model: &'static Model<'static> =
        cortex_m::singleton!(: Model<'static> = model).unwrap_or_else(|| halt::fail("model taken"));
    let supervisor = SupervisorConfig {
        zones: blob_source::zones().unwrap_or_default(),
        ..SupervisorConfig::default()
    };
    let ctl = session::ControllerParts {
        model,
        hidden,
        supervisor,
    };
    let Ok(job) = firmware_bridge::StepJob::new(model, step_hidden, input) else {
        halt::fail("no step job for the model")
    };
    hprintln!("ready: stack high water {} bytes", stack.high_water());
    // SAFETY: PendSV at the lowest priority and SysTick at the highest, before the rounds
    // start: SysTick then counts every millisecond while a round runs, and the rounds preempt
    // the step in thread mode. Nothing here masks by priority (BASEPRI), so no critical
    // section depends on the levels.
    unsafe {
        let mut cp = cortex_m::Peripherals::steal();
        cp.SCB.set_priority(SystemHandler::PendSV, 0xFF);
        cp.SCB.set_priority(SystemHandler::SysTick, 0x00);
    }
    let stepper = session::Stepper {
        model,
        scratch: step_scratch,
    };
    #[cfg(feature = "signed-blobs")]
    let parts = {
        updates.set_spare(spare, supervisor);
        session::UpdateParts { updates, in_use }
    };
    #[cfg(not(feature = "signed-blobs"))]
    let parts = session::UpdateParts { updates };
    session::start(ctl, job, scratch, stepper, &clock, stack, link, parts)
}

/// Every interrupt without a handler of its own: only the link UART's receive is unmasked.
///
/// # Safety
/// Called by the hardware only, as `cortex-m-rt` requires of an exception handler.
#[exception]
unsafe fn DefaultHandler(_irqn: i16) {
    rx::on_interrupt();
}

/// Reports the faulting address and exits QEMU with a failure.
///
/// # Safety
/// Called by the hardware only, with the frame it stacked.
#[exception]
unsafe fn HardFault(ef: &ExceptionFrame) -> ! {
    hprintln!("hard fault at pc {:#010x}", ef.pc());
    halt::exit_failure()
}

#[panic_handler]
fn panic(info: &PanicInfo) -> ! {
    hprintln!("panic: {}", info);
    halt::exit_failure()
}
