//! The control loop, in two contexts (issue 25): the rounds, one per millisecond, in PendSV
//! (pended by every SysTick, above thread mode), and the policy step in thread mode below
//! them. A round polls the controller until a poll makes no progress, sends the uplink after
//! every step and fault and a status every 100 ms; a decision due is taken out of the
//! controller as a [`StepJob`] and handed to thread mode, whose result the first round after
//! it is done hands back (`Controller::finish`). So the supervisor (watchdog, zones, limiter)
//! runs every millisecond whatever the step does, and a step may take most of a period.
//!
//! Rounds are the unit the host replays (log.rs): a round at `ms` polls with `now = ms`, and
//! a round late because one before it took longer than a millisecond is still run, with its
//! own `ms` (and logged as late). A round takes the link bytes that are there when it starts
//! and no others, so how its bytes split between its polls follows from the controller's
//! state and those bytes alone. The log gives each round's byte and poll counts, every change
//! of the supervised output and the round at which each step was handed back, so the replay
//! can feed the host's controller the same bytes in the same polls at the same times, begin
//! and finish the same steps in the same rounds, and check that it decides the same.
//!
//! The two contexts share only the two job slots (`TODO`, `DONE`, each behind a short critical
//! section); the controller, the link and the log belong to the rounds alone, the step's
//! scratch to thread mode alone.

use core::cell::RefCell;
use core::mem::MaybeUninit;
use core::sync::atomic::{AtomicBool, Ordering};

use cortex_m::interrupt::{self, Mutex};
use cortex_m_rt::exception;
use firmware_bridge::control::UPLINK_FRAMED;
use firmware_bridge::wire::{FaultCode, Status, Uplink};
use firmware_bridge::{
    Controller, Encoder, Faults, Instant, Poll, StepJob, SupervisorConfig, Workspace,
};
use policy_core::Model;

use crate::clock::{Clock, Timebase};
use crate::log;
use crate::stack::StackMeter;
use crate::transport::Transport;
use crate::update::Updates;

const STATUS_EVERY_MS: u32 = 100;

/// A step for thread mode to run with its model (a model update swaps it, update.rs), and a
/// step it ran (with its cost in SysTick nanoseconds).
type Todo = (StepJob<'static>, &'static Model<'static>);
static TODO: Mutex<RefCell<Option<Todo>>> = Mutex::new(RefCell::new(None));
static DONE: Mutex<RefCell<Option<(StepJob<'static>, u64)>>> = Mutex::new(RefCell::new(None));

/// Everything the rounds own. Set once by [`start`] before [`INSTALLED`], then touched by
/// PendSV alone. Uninitialised, not `Option`: `None` of this type is not all zero bytes, and
/// would put ~20 KB in `.data` (flash and a copy at boot) instead of `.bss`.
static mut ROUNDS: MaybeUninit<Rounds> = MaybeUninit::uninit();
static INSTALLED: AtomicBool = AtomicBool::new(false);

/// The link as the rounds hold it.
pub type Link = dyn Transport + Send;

pub struct Rounds {
    ctl: Controller<'static, 'static, 'static>,
    ws: Workspace<'static, 'static>,
    /// The rounds' scratch (where feature frames stream in), lent anew through `ws` whenever
    /// it is spent.
    scratch: *mut f32,
    scratch_len: usize,
    /// The job, while no step is out.
    spare: Option<StepJob<'static>>,
    link: &'static mut Link,
    time: Timebase,
    stack: StackMeter,
    next: u32,
    logged: Option<RoundEnd>,
    out: [u8; UPLINK_FRAMED],
    /// The model the controller and the job run (thread mode gets it with each job).
    model: &'static Model<'static>,
    /// Model updates (wire schema 8): the messages the controller hands out, the swap.
    updates: Updates,
    /// The buffers the controller and the job hold (swapped with the spare on an update).
    #[cfg(feature = "signed-blobs")]
    in_use: crate::update::BufferSet,
}

/// What thread mode steps with: the model (until an update swaps it) and the step's own
/// scratch.
pub struct Stepper {
    pub model: &'static Model<'static>,
    pub scratch: &'static mut [f32],
}

/// What the rounds' controller is built from. It is built in [`install`], whose frame is
/// gone before the steps run: built in the boot's frame, which never returns, the controller
/// (~55 KB) and its `Result` stayed on the stack under every step and round.
pub struct ControllerParts {
    pub model: &'static Model<'static>,
    pub hidden: &'static mut [f32],
    pub supervisor: SupervisorConfig,
}

/// The update side the rounds own, and (with updates) the buffer set the controller and the
/// job hold.
pub struct UpdateParts {
    pub updates: Updates,
    #[cfg(feature = "signed-blobs")]
    pub in_use: crate::update::BufferSet,
}

/// Installs the rounds (they start at the millisecond after the first PendSV) and runs the steps they hand
/// over, forever. `scratch` is the rounds' (feature frames are streamed into it).
// Each argument is a separate piece of the boot's hand-over; grouping them would only
// rename the list.
#[allow(clippy::too_many_arguments)]
pub fn start(
    ctl: ControllerParts,
    job: StepJob<'static>,
    scratch: &'static mut [f32],
    stepper: Stepper,
    clock: &Clock,
    stack: StackMeter,
    link: &'static mut Link,
    parts: UpdateParts,
) -> ! {
    let time = clock.timebase();
    install(ctl, job, scratch, stepper.model, time, stack, link, parts);
    steps(stepper, time)
}

/// Builds the rounds and moves them into their static. A function of its own, never inlined,
/// so that the `Rounds` built here (the controller's size and more, ~70 KB) leaves the stack
/// before thread mode's steps run below it: kept in `start`'s frame, which never returns, it
/// took that much from every step's stack.
#[inline(never)]
#[allow(clippy::too_many_arguments)]
fn install(
    ControllerParts {
        model: ctl_model,
        hidden,
        supervisor,
    }: ControllerParts,
    job: StepJob<'static>,
    scratch: &'static mut [f32],
    model: &'static Model<'static>,
    time: Timebase,
    stack: StackMeter,
    link: &'static mut Link,
    parts: UpdateParts,
) {
    let ctl = match Controller::new(ctl_model, hidden, supervisor) {
        Ok(c) => c,
        Err(_) => crate::halt::fail("controller refused the model"),
    };
    let (ptr, len) = (scratch.as_mut_ptr(), scratch.len());
    let rounds = Rounds {
        ctl,
        ws: Workspace::new(scratch),
        scratch: ptr,
        scratch_len: len,
        spare: Some(job),
        link,
        time,
        stack,
        // Set by the first PendSV (0 is never a round: the first is at least millisecond 1).
        next: 0,
        logged: None,
        out: [0u8; UPLINK_FRAMED],
        model,
        updates: parts.updates,
        #[cfg(feature = "signed-blobs")]
        in_use: parts.in_use,
    };
    // SAFETY: PendSV, the only other user of ROUNDS, touches it only once INSTALLED is set
    // (below, after this write), and `install` runs once (from `start`, which never
    // returns): the write is exclusive, and nothing was there to drop.
    unsafe { (*core::ptr::addr_of_mut!(ROUNDS)).write(rounds) };
    INSTALLED.store(true, Ordering::Release);
}

/// Thread mode: runs each step the rounds hand over, sleeping in between.
fn steps(Stepper { scratch, .. }: Stepper, time: Timebase) -> ! {
    loop {
        // Taken, or slept on, with interrupts masked: a job posted between the look and the
        // `wfi` still wakes the core (a pending interrupt ends `wfi` even while masked).
        let job = interrupt::free(|cs| {
            let job = TODO.borrow(cs).borrow_mut().take();
            if job.is_none() {
                cortex_m::asm::wfi();
            }
            job
        });
        if let Some((mut job, model)) = job {
            let t0 = time.now_ns();
            job.run(model, scratch);
            let ns = time.now_ns().saturating_sub(t0);
            interrupt::free(|cs| *DONE.borrow(cs).borrow_mut() = Some((job, ns)));
        }
    }
}

/// Every round due by now, in order (more than one only after a round that overran).
#[exception]
fn PendSV() {
    if !INSTALLED.load(Ordering::Acquire) {
        return;
    }
    // SAFETY: ROUNDS was initialised before INSTALLED was set (Release, read here with
    // Acquire) and is never written again; PendSV is its only user from then on and does not
    // preempt itself, so this borrow is unique.
    let r = unsafe { (*core::ptr::addr_of_mut!(ROUNDS)).assume_init_mut() };
    if r.next == 0 {
        // The first round is the millisecond after the rounds are in place: the set-up before
        // (moving the controller into its static, ~100 KB) may cross a millisecond, and is not
        // a round overrunning its own.
        r.next = r.time.now_ms() + 1;
        log::boot(r.next);
    }
    while r.next <= r.time.now_ms() {
        r.round();
        r.next += 1;
    }
}

/// Whether a poll moved anything; a round ends at the first poll that did not.
/// `policy-tools hil` replays with the same rule.
fn progressed(p: &Poll, began: bool, spent: bool) -> bool {
    p.consumed > 0 || began || spent
}

impl Rounds {
    fn round(&mut self) {
        let ms = self.next;
        let now = Instant::from_millis(u64::from(ms));
        let started = self.time.now_ms();
        if started > ms {
            log::late(ms, started);
        }
        self.link.fill(ms);
        // A step thread mode finished hands back first: it drives from this round's polls.
        let done = interrupt::free(|cs| DONE.borrow(cs).borrow_mut().take());
        let mut stepped = None;
        if let Some((mut job, ns)) = done {
            stepped = self.ctl.finish(&mut job, now).map(|out| (out, ns));
            log::handed_back(ms);
            self.spare = Some(job);
        }
        let (mut consumed, mut polls) = (0u32, 0u32);
        loop {
            let p = self.ctl.poll(&mut self.ws, self.link.pending(), now);
            self.link.consume(p.consumed);
            consumed += p.consumed as u32;
            if let Some((out, ns)) = stepped.take() {
                let high = self.stack.high_water() as u32;
                log::step(ms, p.command.frame, ns, high, out.logits());
                self.send(&Uplink::Command(p.command));
            }
            if let Some(f) = p.fault {
                self.send(&Uplink::Fault(f));
            }
            let mut began = false;
            if let (Some(d), Some(job)) = (p.due, self.spare.as_mut()) {
                if self.ctl.begin(&mut self.ws, &d, job, now) {
                    let job = self.spare.take().map(|j| (j, self.model));
                    interrupt::free(|cs| *TODO.borrow(cs).borrow_mut() = job);
                    began = true;
                }
            }
            // An update message (schema 8) waits until taken; the next is held until then.
            let updated = match self.ctl.take_update() {
                Some(msg) => {
                    let r = self.updates.handle(msg);
                    self.send(&Uplink::Update(r));
                    true
                }
                None => false,
            };
            let spent = self.ws.is_spent();
            if spent {
                // SAFETY: `scratch` is the rounds' part of the static arena, split off once
                // at boot and reachable only through `ws`; `ws` is spent, so it holds no
                // borrow of it (a spent workspace owns nothing), and this is the only one.
                let scratch =
                    unsafe { core::slice::from_raw_parts_mut(self.scratch, self.scratch_len) };
                self.ws = Workspace::new(scratch);
            }
            if progressed(&p, began, spent) || updated {
                polls += 1;
                continue;
            }
            if polls > 0 {
                log::round(ms, consumed, polls);
            }
            let end = RoundEnd::of(&p);
            if self.logged != Some(end) {
                log::supervised(ms, p.command.v, p.command.w, p.faults.0);
                self.logged = Some(end);
            }
            if ms.is_multiple_of(STATUS_EVERY_MS) {
                let status = self.ctl.status();
                self.send(&Uplink::Status(status));
            }
            #[cfg(feature = "signed-blobs")]
            self.update_boundary(&p);
            return;
        }
    }

    /// The step boundary an update waits for (update.rs): a verified image, no episode
    /// running, the wheels at zero, no step out and no frame in the workspace. Then the
    /// golden trace, and on a switch the new model's controller and job. Never inlined: the
    /// swap holds a new `Controller` (~55 KB) by value, and inlined into `round` that frame
    /// was reserved on PendSV's stack in every round, not only at an update.
    #[cfg(feature = "signed-blobs")]
    #[inline(never)]
    fn update_boundary(&mut self, p: &Poll) {
        if let Some(r) = self.updates.take_first() {
            self.send(&Uplink::Update(r));
        }
        let idle = matches!(self.ws, Workspace::Idle(_) | Workspace::Spent);
        let still = p.command.v == 0.0 && p.command.w == 0.0;
        let running = self.ctl.mode() == firmware_bridge::Mode::Running;
        if !self.updates.pending() || self.spare.is_none() || running || !still || !idle {
            return;
        }
        self.ws = Workspace::Spent;
        // SAFETY: the rounds' scratch, split off once at boot and reachable only through
        // `ws`, which is spent (it holds nothing) and is lent anew only after this borrow.
        let scratch = unsafe { core::slice::from_raw_parts_mut(self.scratch, self.scratch_len) };
        let mut reports = heapless::Vec::<firmware_bridge::wire::UpdateReport, 4>::new();
        // SAFETY: `in_use` is the set `ctl` and the spare job hold; on a switch `confirm`
        // overwrites `ctl` and the job is replaced below before anything else runs (this is
        // PendSV, and thread mode holds no job: `spare`).
        let swap = unsafe {
            self.updates
                .confirm(scratch, &mut self.ctl, self.in_use, |r| {
                    let _ = reports.push(r);
                })
        };
        if let Some(swap) = swap {
            self.spare = Some(swap.job);
            self.model = swap.model;
            self.in_use = swap.set;
        }
        for r in reports {
            self.send(&Uplink::Update(r));
        }
        // SAFETY: as above; the trace's borrow of the scratch has ended.
        let scratch = unsafe { core::slice::from_raw_parts_mut(self.scratch, self.scratch_len) };
        self.ws = Workspace::new(scratch);
    }

    fn send(&mut self, msg: &Uplink) {
        if let Ok(n) = self.ctl.encode_uplink(msg, &mut self.out) {
            self.link.write(&self.out[..n]);
        }
    }
}

/// The supervised output a round ended with, as bits (a change is what the log records).
#[derive(Clone, Copy, PartialEq)]
struct RoundEnd {
    v: u32,
    w: u32,
    faults: u16,
}

impl RoundEnd {
    fn of(p: &Poll) -> Self {
        RoundEnd {
            v: p.command.v.to_bits(),
            w: p.command.w.to_bits(),
            faults: p.faults.0,
        }
    }
}

/// A blob that failed validation: no controller, no command ever. The link is drained (so the
/// host is never blocked) and answered with the fault and a status, every 100 ms, forever.
pub fn refuse(fault: FaultCode, clock: &Clock, link: &mut dyn Transport) -> ! {
    let mut out = [0u8; UPLINK_FRAMED];
    let mut uplink: Encoder<{ firmware_bridge::control::UPLINK_PACKET }> = Encoder::new();
    let mut next = clock.now_ms();
    loop {
        while clock.now_ms() < next {
            cortex_m::asm::wfi();
        }
        link.fill(next);
        let n = link.pending().len();
        link.consume(n);
        let status = Status {
            mode: 0,
            faults: Faults::LINK_CLOSED,
            session: 0,
            episode: 0,
            counters: Default::default(),
        };
        for msg in [Uplink::Fault(fault), Uplink::Status(status)] {
            if let Ok(n) = uplink.encode(&msg, &mut out) {
                link.write(&out[..n]);
            }
        }
        next += STATUS_EVERY_MS;
    }
}
