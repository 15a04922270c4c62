//! The control loop: one round per millisecond, each round polling the controller until it
//! makes no progress, the uplink after every step and fault, a status every 100 ms.
//!
//! Rounds are the unit the host replays (log.rs): a round at `ms` polls with `now = ms`, and
//! a round late because a step took longer than a millisecond is still run, with its own
//! `ms`. A round takes the link bytes that are there when it starts and no others (bytes
//! arriving during it wait for the next round), so how its bytes split between its polls
//! follows from the controller's state and those bytes alone, not from when the emulator
//! delivered them. The log gives each round's byte and poll counts and every change of the
//! supervised output, so the replay can feed the host's controller the same bytes in the same
//! polls at the same times and check that it decides the same, round by round.

use firmware_bridge::control::UPLINK_FRAMED;
use firmware_bridge::wire::{FaultCode, Status, Uplink};
use firmware_bridge::{Controller, Encoder, Faults, Instant, Poll, Workspace};

use crate::clock::Clock;
use crate::log;
use crate::stack::StackMeter;
use crate::transport::Transport;

const STATUS_EVERY_MS: u32 = 100;

/// Whether a poll moved anything; a round ends at the first poll that did not.
/// `policy-tools hil` replays with the same rule.
fn progressed(p: &Poll, spent: bool) -> bool {
    p.consumed > 0 || p.stepped.is_some() || spent
}

pub fn run(
    ctl: &mut Controller<'_, '_, '_>,
    scratch: &mut [f32],
    clock: &Clock,
    stack: &StackMeter,
    link: &mut dyn Transport,
) -> ! {
    let mut out = [0u8; UPLINK_FRAMED];
    let mut next = clock.now_ms();
    log::boot(next);
    let mut in_round = false;
    let mut consumed = 0u32;
    let mut polls = 0u32;
    let mut logged: Option<RoundEnd> = None;
    loop {
        let mut ws = Workspace::new(&mut *scratch);
        loop {
            if !in_round {
                while clock.now_ms() < next {
                    cortex_m::asm::wfi();
                }
                in_round = true;
                consumed = 0;
                polls = 0;
                link.fill(next);
            }
            let t0 = clock.now_ns();
            let p = ctl.poll_and_decide(
                &mut ws,
                link.pending(),
                Instant::from_millis(u64::from(next)),
            );
            // Saturating: QEMU's SysTick can read a little behind across a stall of the host, so
            // two reads are not always ordered (one poll once showed 2^64 - 159 us).
            let ns = clock.now_ns().saturating_sub(t0);
            link.consume(p.consumed);
            consumed += p.consumed as u32;
            if let Some(step) = &p.stepped {
                log::step(
                    next,
                    p.command.frame,
                    ns,
                    stack.high_water() as u32,
                    step.logits(),
                );
                send(ctl, &Uplink::Command(p.command), &mut out, link);
            }
            if let Some(f) = p.fault {
                send(ctl, &Uplink::Fault(f), &mut out, link);
            }
            let spent = ws.is_spent();
            if progressed(&p, spent) {
                polls += 1;
            } else {
                if polls > 0 {
                    log::round(next, consumed, polls);
                }
                let end = RoundEnd::of(&p);
                if logged != Some(end) {
                    log::supervised(next, p.command.v, p.command.w, p.faults.0);
                    logged = Some(end);
                }
                if next.is_multiple_of(STATUS_EVERY_MS) {
                    let status = ctl.status();
                    send(ctl, &Uplink::Status(status), &mut out, link);
                }
                in_round = false;
                next += 1;
            }
            if spent {
                break;
            }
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

fn send(ctl: &mut Controller<'_, '_, '_>, msg: &Uplink, out: &mut [u8], link: &mut dyn Transport) {
    if let Ok(n) = ctl.encode_uplink(msg, out) {
        link.write(&out[..n]);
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
