//! The firmware's poll log (firmware/src/log.rs) and the host replay: firmware-bridge's
//! `Controller` over policy-core on the host, fed the same bytes at the same times, round by
//! round, as the firmware logged them.

use std::collections::BTreeMap;

use firmware_bridge::wire::Command;
use firmware_bridge::{Controller, Instant, Poll, SupervisorConfig, Workspace};
use policy_core::{Model, StepOutput};

use super::hil_error;
use crate::error::ToolError;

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

#[derive(Clone, Debug, Default, PartialEq)]
pub struct PollLog {
    pub boot_ms: Option<u32>,
    /// Link bytes consumed by the round at each millisecond (absent: none).
    pub rounds: BTreeMap<u32, u32>,
    pub steps: Vec<TargetStep>,
}

fn take<const N: usize>(b: &[u8], at: &mut usize) -> Option<[u8; N]> {
    let v = b.get(*at..*at + N)?.try_into().ok()?;
    *at += N;
    Some(v)
}

impl PollLog {
    /// Parses the log; a record cut short at the end (QEMU killed mid-write) is ignored.
    pub fn parse(b: &[u8]) -> Result<Self, ToolError> {
        let mut log = PollLog::default();
        let mut at = 0;
        let u32_at = |at: &mut usize| take::<4>(b, at).map(u32::from_le_bytes);
        while at < b.len() {
            let tag = b[at];
            at += 1;
            match tag {
                b'B' => match u32_at(&mut at) {
                    Some(ms) => log.boot_ms = Some(ms),
                    None => break,
                },
                b'R' => match (u32_at(&mut at), u32_at(&mut at)) {
                    (Some(ms), Some(n)) => {
                        log.rounds.insert(ms, n);
                    }
                    _ => break,
                },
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
                }
                other => {
                    return Err(hil_error(format!(
                        "firmware poll log: unknown record tag {other:#04x} at byte {}",
                        at - 1
                    )))
                }
            }
        }
        Ok(log)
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
/// neither consumed, stepped, nor spent the workspace.
fn progressed(p: &Poll, spent: bool) -> bool {
    p.consumed > 0 || p.stepped.is_some() || spent
}

/// Replays `stream` (every byte the host sent, in order) through a host `Controller`, one
/// round per millisecond from the log's first round to its last, each round offered exactly
/// the bytes the firmware's round consumed.
pub fn replay(model: &Model<'_>, stream: &[u8], log: &PollLog) -> Result<Vec<HostStep>, ToolError> {
    let Some(boot) = log.boot_ms else {
        return Ok(Vec::new());
    };
    let last = log
        .rounds
        .keys()
        .copied()
        .chain(log.steps.iter().map(|s| s.ms))
        .max()
        .unwrap_or(boot);
    let req = model.requirements();
    let mut scratch = vec![0f32; req.scratch_f32];
    let mut hidden = vec![0f32; req.hidden_f32];
    let mut ctl = Controller::new(model, &mut hidden, SupervisorConfig::default())
        .map_err(|e| hil_error(e.to_string()))?;
    let mut steps = Vec::new();
    let mut cursor = 0usize;
    let mut ms = boot;
    let mut used = 0usize;
    'rounds: loop {
        let mut ws = Workspace::new(&mut scratch);
        loop {
            if ms > last {
                break 'rounds;
            }
            let budget = log.rounds.get(&ms).copied().unwrap_or(0) as usize;
            let end = (cursor + budget.saturating_sub(used)).min(stream.len());
            let p = ctl.poll(
                &mut ws,
                &stream[cursor..end],
                Instant::from_millis(u64::from(ms)),
            );
            cursor += p.consumed;
            used += p.consumed;
            if let Some(output) = p.stepped {
                steps.push(HostStep {
                    ms,
                    frame: p.command.frame,
                    output,
                    command: p.command,
                });
            }
            let spent = ws.is_spent();
            if !progressed(&p, spent) {
                if used != budget {
                    return Err(hil_error(format!(
                        "replay diverged at {ms} ms: the firmware's round consumed {budget} bytes, the host's {used}"
                    )));
                }
                ms += 1;
                used = 0;
            }
            if spent {
                break;
            }
        }
    }
    Ok(steps)
}
