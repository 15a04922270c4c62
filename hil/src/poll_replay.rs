//! The firmware's poll log (firmware/src/log.rs) and the host replay: firmware-bridge's
//! `Controller` over policy-core on the host, fed the same bytes in the same polls at the same
//! times, round by round, as the firmware logged them. The replay checks every round's byte
//! and poll counts as it goes and records every change of its supervised output, which
//! [`super::Report`] compares with the firmware's: the host's decisions are then the
//! firmware's own timeline recomputed, not a second run that happens to agree.

use std::collections::BTreeMap;

use firmware_bridge::wire::Command;
use firmware_bridge::{Controller, Instant, Poll, StepJob, SupervisorConfig, Workspace};
use policy_core::{Model, StepOutput};

use crate::error::HilError;
use crate::run_error::RunError;

/// One step the firmware logged.
#[derive(Clone, Debug, PartialEq)]
pub struct TargetStep {
    pub ms: u32,
    pub frame: u32,
    /// SysTick time of the poll that stepped (emulated instructions under `-icount shift=0`).
    pub ns: u64,
    pub stack_high_water: u32,
    pub logits: Vec<f32>,
}

/// What one round did with the link: bytes consumed, in how many polls that progressed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Round {
    pub consumed: u32,
    pub polls: u32,
}

/// The supervised output at the end of a round: the wheel command and the fault bits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Supervised {
    pub ms: u32,
    pub v: f32,
    pub w: f32,
    pub faults: u16,
}

impl Supervised {
    /// Equal bit for bit (so -0.0 and 0.0 differ, as they would on the wheels' bus).
    pub fn same_bits(&self, other: &Supervised) -> bool {
        (self.ms, self.v.to_bits(), self.w.to_bits(), self.faults)
            == (other.ms, other.v.to_bits(), other.w.to_bits(), other.faults)
    }

    fn of(ms: u32, p: &Poll) -> Self {
        Supervised {
            ms,
            v: p.command.v,
            w: p.command.w,
            faults: p.faults.0,
        }
    }
}

#[derive(Clone, Debug, Default, PartialEq)]
pub struct PollLog {
    pub boot_ms: Option<u32>,
    /// The rounds that made progress, by millisecond (absent: one poll, no progress).
    pub rounds: BTreeMap<u32, Round>,
    pub steps: Vec<TargetStep>,
    /// Every change of the supervised output, in order.
    pub supervised: Vec<Supervised>,
    /// The rounds at whose start a step was handed back (`J`), in order: the k-th closes the
    /// k-th step begun.
    pub handed_back: Vec<u32>,
    /// Rounds that started late (`L`): the round's millisecond and SysTick's at its start.
    pub late: Vec<(u32, u32)>,
    /// The last round whose records are all in the log (QEMU is killed at any instant, so
    /// the round it was in may be cut short).
    pub complete_until: Option<u32>,
}

fn take<const N: usize>(b: &[u8], at: &mut usize) -> Option<[u8; N]> {
    let v = b.get(*at..*at + N)?.try_into().ok()?;
    *at += N;
    Some(v)
}

impl PollLog {
    /// Parses the log; a record cut short at the end (QEMU killed mid-write) is ignored.
    pub fn parse(b: &[u8]) -> Result<Self, HilError> {
        Self::parse_whole(b).map(|(log, _)| log)
    }

    /// [`Self::parse`], and how many bytes of `b` its whole records take: a reader of the log
    /// as QEMU writes it (`pil`'s tail) keeps the rest, a record cut short, for the next read.
    pub fn parse_whole(b: &[u8]) -> Result<(Self, usize), HilError> {
        let mut log = PollLog::default();
        let mut at = 0;
        // Where the last whole record ended.
        let mut whole = 0;
        let u32_at = |at: &mut usize| take::<4>(b, at).map(u32::from_le_bytes);
        let f32_at = |at: &mut usize| take::<4>(b, at).map(f32::from_le_bytes);
        // The millisecond of the last record read, and whether it ended its round.
        let mut last: Option<(u32, bool)> = None;
        while at < b.len() {
            let tag = b[at];
            let tag_at = at;
            at += 1;
            match tag {
                b'B' => match u32_at(&mut at) {
                    Some(ms) => {
                        log.boot_ms = Some(ms);
                        last = Some((ms, false));
                    }
                    None => break,
                },
                b'P' => match (u32_at(&mut at), u32_at(&mut at), u32_at(&mut at)) {
                    (Some(ms), Some(consumed), Some(polls)) => {
                        log.rounds.insert(ms, Round { consumed, polls });
                        last = Some((ms, false));
                    }
                    _ => break,
                },
                b'C' => {
                    let rec = (
                        u32_at(&mut at),
                        f32_at(&mut at),
                        f32_at(&mut at),
                        take::<2>(b, &mut at).map(u16::from_le_bytes),
                    );
                    let (Some(ms), Some(v), Some(w), Some(faults)) = rec else {
                        break;
                    };
                    log.supervised.push(Supervised { ms, v, w, faults });
                    last = Some((ms, true));
                }
                b'S' => {
                    let head = (
                        u32_at(&mut at),
                        u32_at(&mut at),
                        take::<8>(b, &mut at).map(u64::from_le_bytes),
                        u32_at(&mut at),
                        take::<1>(b, &mut at),
                    );
                    let (Some(ms), Some(frame), Some(ns), Some(stack), Some([n])) = head else {
                        break;
                    };
                    let mut logits = Vec::with_capacity(n as usize);
                    for _ in 0..n {
                        match take::<4>(b, &mut at) {
                            Some(v) => logits.push(f32::from_le_bytes(v)),
                            None => break,
                        }
                    }
                    if logits.len() < n as usize {
                        break;
                    }
                    log.steps.push(TargetStep {
                        ms,
                        frame,
                        ns,
                        stack_high_water: stack,
                        logits,
                    });
                    last = Some((ms, false));
                }
                b'J' => match u32_at(&mut at) {
                    Some(ms) => {
                        log.handed_back.push(ms);
                        last = Some((ms, false));
                    }
                    None => break,
                },
                b'L' => match (u32_at(&mut at), u32_at(&mut at)) {
                    (Some(ms), Some(now)) => {
                        log.late.push((ms, now));
                        last = Some((ms, false));
                    }
                    _ => break,
                },
                b'R' => return Err(HilError::PollLogOutdated { at: tag_at }),
                tag => return Err(HilError::PollLogTag { tag, at: tag_at }),
            }
            whole = at;
        }
        // A round's records end with its `C`, when it has one; without it the round may have
        // been cut (or merely kept its output), so only the rounds before it count.
        log.complete_until = last.and_then(
            |(ms, ended)| {
                if ended {
                    Some(ms)
                } else {
                    ms.checked_sub(1)
                }
            },
        );
        Ok((log, whole))
    }
}

/// One step of the host replay.
#[derive(Clone, Debug, PartialEq)]
pub struct HostStep {
    pub ms: u32,
    pub frame: u32,
    pub output: StepOutput,
    pub command: Command,
}

/// The firmware's round rule (firmware/src/session.rs): a round ends at the first poll that
/// neither consumed, began a step, nor spent the workspace.
fn progressed(p: &Poll, began: bool, spent: bool) -> bool {
    p.consumed > 0 || began || spent
}

/// What the host's controller did over the firmware's timeline.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Replay {
    pub steps: Vec<HostStep>,
    /// Every change of the supervised output, as the firmware logs its own.
    pub supervised: Vec<Supervised>,
    /// Rounds replayed (one per millisecond the log covers).
    pub rounds: u32,
    /// Each step's round of `begin` and, once handed back, of `finish`.
    pub jobs: Vec<(u32, Option<u32>)>,
}

/// Replays `stream` (every byte the host sent, in order) through a host `Controller`, one
/// round per millisecond from the log's first round to its last complete one, each round
/// offered exactly the bytes the firmware's round consumed. The firmware's round had only the
/// bytes there at its start, so its polls took them as the host's do; a round that consumes
/// other bytes or takes other polls than the firmware's is an error, not a difference. Steps
/// run as the firmware runs them (firmware/src/session.rs): begun at the first poll where a
/// decision is due and no step is out, handed back at the start of the round the log's `J`
/// names; the host runs the step right then.
pub fn replay(model: &Model<'_>, stream: &[u8], log: &PollLog) -> Result<Replay, RunError> {
    let (Some(boot), Some(last)) = (log.boot_ms, log.complete_until) else {
        return Ok(Replay::default());
    };
    let req = model.requirements();
    let mut scratch = vec![0f32; req.scratch_f32];
    let mut step_scratch = vec![0f32; req.scratch_f32];
    let mut hidden = vec![0f32; req.hidden_f32];
    let mut step_hidden = vec![0f32; req.hidden_f32];
    let mut input = vec![0f32; StepJob::input_f32(model)];
    let mut ctl = Controller::new(model, &mut hidden, SupervisorConfig::default())?;
    let mut job = StepJob::new(model, &mut step_hidden, &mut input)?;
    let mut out = Replay::default();
    let mut handed_back = log.handed_back.iter().copied().peekable();
    let mut cursor = 0usize;
    let mut ms = boot;
    let mut done = Round::default();
    // The step handed back at this round's start, until the round's first poll reports it.
    let mut stepped: Option<StepOutput> = None;
    let mut round_started = false;
    'rounds: loop {
        let mut ws = Workspace::new(&mut scratch);
        loop {
            if ms > last {
                break 'rounds;
            }
            let now = Instant::from_millis(u64::from(ms));
            if !round_started {
                round_started = true;
                if handed_back.next_if_eq(&ms).is_some() {
                    job.run(model, &mut step_scratch);
                    stepped = ctl.finish(&mut job, now);
                    if let Some(j) = out.jobs.last_mut() {
                        j.1 = Some(ms);
                    }
                }
            }
            let want = log.rounds.get(&ms).copied().unwrap_or_default();
            let end =
                (cursor + want.consumed.saturating_sub(done.consumed) as usize).min(stream.len());
            let p = ctl.poll(&mut ws, &stream[cursor..end], now);
            cursor += p.consumed;
            done.consumed += p.consumed as u32;
            if let Some(output) = stepped.take() {
                out.steps.push(HostStep {
                    ms,
                    frame: p.command.frame,
                    output,
                    command: p.command,
                });
            }
            // `begin` refuses while a step is out, as the firmware has no spare job then.
            let began = p.due.is_some_and(|d| ctl.begin(&mut ws, &d, &mut job, now));
            if began {
                out.jobs.push((ms, None));
            }
            let spent = ws.is_spent();
            let moved = progressed(&p, began, spent);
            if moved {
                done.polls += 1;
            }
            if done.polls > want.polls || !moved {
                if done != want {
                    return Err(HilError::ReplayDiverged {
                        ms,
                        firmware: want,
                        host: done,
                    }
                    .into());
                }
                let now = Supervised::of(ms, &p);
                if out.supervised.last().is_none_or(|s| {
                    (s.v.to_bits(), s.w.to_bits(), s.faults)
                        != (now.v.to_bits(), now.w.to_bits(), now.faults)
                }) {
                    out.supervised.push(now);
                }
                out.rounds += 1;
                ms += 1;
                done = Round::default();
                round_started = false;
            }
            if spent {
                break;
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
#[path = "poll_replay_tests.rs"]
mod tests;
