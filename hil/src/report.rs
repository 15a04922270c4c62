//! The on-target report: each step the firmware took against the host replay of the same
//! bytes (actions, supervised commands, logits), every change of the supervised output over
//! the whole session against the replay's, with the firmware's footprint, step cost and
//! stack, as a table and as JSON.

use std::collections::BTreeMap;

use firmware_bridge::wire::{Command, FaultCode};
use serde_json::{json, Value};

use crate::console::footprint;
use crate::poll_replay::{PollLog, Replay, Supervised, TargetStep};
use crate::qemu::Board;
use crate::session::Uplinks;

/// On-target against the host replay, step by step.
pub struct Report {
    board: &'static str,
    footprint: Value,
    icount: bool,
    bytes_sent: usize,
    steps_sent: usize,
    target_steps: usize,
    host_steps: usize,
    /// Frames stepped on one side only.
    frame_mismatches: Vec<u32>,
    actions_equal: usize,
    commands_equal: usize,
    uplink_commands_equal: usize,
    logits_bit_identical: usize,
    logits_max_abs_diff: f64,
    first_difference: Option<String>,
    rounds_replayed: u32,
    /// Changes of the supervised output (wheel command, fault bits) the firmware logged, and
    /// the host's over the same rounds.
    supervised_target: usize,
    supervised_host: usize,
    /// How many of them agree, in order, bit for bit, before the first that does not.
    supervised_equal: usize,
    first_supervised_difference: Option<String>,
    unanswered: Vec<usize>,
    step_cost: Vec<u64>,
    stack_high_water: u32,
    faults: Vec<String>,
    undecodable: usize,
    /// Rounds that started late (`L` records): how many, and the worst lateness in ms.
    late_rounds: usize,
    max_lateness_ms: u32,
    /// The first late rounds' milliseconds, to find what held them up.
    late_round_ms: Vec<u32>,
    /// Steps begun and handed back, and the longest time one was out, in rounds.
    jobs: usize,
    longest_job_ms: u32,
    stop_zone: Value,
}

/// Faults by kind, e.g. `FrameDropped(reason 5) x2`.
fn fault_summary(faults: &[FaultCode]) -> Vec<String> {
    let mut counts: BTreeMap<String, usize> = Default::default();
    for f in faults {
        let key = match f {
            FaultCode::FrameDropped { reason, .. } => format!("FrameDropped(reason {reason})"),
            FaultCode::SourceStale { source } => format!("SourceStale({source:#06x})"),
            other => format!("{other:?}"),
        };
        *counts.entry(key).or_default() += 1;
    }
    counts
        .into_iter()
        .map(|(k, n)| format!("{k} x{n}"))
        .collect()
}

/// What the firmware's supervisor did about the obstacle the host put in the stop zone at
/// `entered` (its ms): the step out then (begun before, handed back after), the first round
/// whose output carries `STOP_ZONE`, the forward speed then and the first round at zero
/// forward speed, and whether any round in between started late.
fn stop_zone(entered: u32, log: &PollLog, replay: &Replay) -> Value {
    use firmware_bridge::Faults;
    let step_out = replay
        .jobs
        .iter()
        .find(|(b, j)| *b <= entered && j.is_none_or(|j| j > entered));
    let after: Vec<&Supervised> = log.supervised.iter().filter(|s| s.ms >= entered).collect();
    let before = log.supervised.iter().rev().find(|s| s.ms < entered);
    let stop = after
        .iter()
        .find(|s| s.faults & Faults::STOP_ZONE != 0)
        .map(|s| s.ms);
    let zero = after
        .iter()
        .find(|s| s.faults & Faults::STOP_ZONE != 0 && s.v <= 0.0)
        .map(|s| s.ms);
    let until = zero.or(stop).unwrap_or(entered);
    let late = log
        .late
        .iter()
        .filter(|(ms, _)| (entered..=until).contains(ms))
        .count();
    json!({
        "entered_ms": entered,
        "steps_out": replay.jobs,
        "step_out": step_out.map(|(b, j)| json!({"begun_ms": b, "handed_back_ms": j})),
        "v_before": before.map(|s| s.v),
        "first_stop_zone_ms": stop,
        "v_zero_ms": zero,
        "late_rounds_until_stopped": late,
    })
}

impl Report {
    #[allow(clippy::too_many_arguments)]
    pub(super) fn new(
        board: Board,
        icount: bool,
        console: &str,
        log: &PollLog,
        replay: &Replay,
        uplinks: &Uplinks,
        unanswered: Vec<usize>,
        frames_sent: usize,
        bytes_sent: usize,
        zone_entered: Option<u32>,
    ) -> Self {
        let host = &replay.steps;
        // Steps in a round the log has only in part (QEMU killed mid-round) were not replayed.
        let covered = |ms: u32| log.complete_until.is_some_and(|last| ms <= last);
        let target: Vec<&TargetStep> = log.steps.iter().filter(|s| covered(s.ms)).collect();
        let target_supervised: Vec<&Supervised> =
            log.supervised.iter().filter(|s| covered(s.ms)).collect();
        let supervised_equal = target_supervised
            .iter()
            .zip(&replay.supervised)
            .take_while(|(t, h)| t.same_bits(h))
            .count();
        let first_supervised_difference = (supervised_equal < target_supervised.len()
            || supervised_equal < replay.supervised.len())
        .then(|| {
            let show = |s: Option<&Supervised>| {
                s.map_or("nothing".to_string(), |s| {
                    format!("{} ms v {} w {} faults {:#06x}", s.ms, s.v, s.w, s.faults)
                })
            };
            format!(
                "change {supervised_equal}: target {}, host {}",
                show(target_supervised.get(supervised_equal).copied()),
                show(replay.supervised.get(supervised_equal))
            )
        });
        let mut r = Report {
            board: board.machine(),
            footprint: footprint(console),
            icount,
            bytes_sent,
            steps_sent: frames_sent,
            target_steps: target.len(),
            host_steps: host.len(),
            frame_mismatches: Vec::new(),
            actions_equal: 0,
            commands_equal: 0,
            uplink_commands_equal: 0,
            logits_bit_identical: 0,
            logits_max_abs_diff: 0.0,
            first_difference: None,
            rounds_replayed: replay.rounds,
            supervised_target: target_supervised.len(),
            supervised_host: replay.supervised.len(),
            supervised_equal,
            first_supervised_difference,
            unanswered,
            step_cost: target.iter().map(|s| s.ns).collect(),
            stack_high_water: target.iter().map(|s| s.stack_high_water).max().unwrap_or(0),
            faults: fault_summary(&uplinks.faults),
            undecodable: uplinks.undecodable,
            late_rounds: log.late.len(),
            max_lateness_ms: log.late.iter().map(|(ms, now)| now - ms).max().unwrap_or(0),
            late_round_ms: log.late.iter().take(8).map(|(ms, _)| *ms).collect(),
            jobs: replay.jobs.len(),
            longest_job_ms: replay
                .jobs
                .iter()
                .filter_map(|(b, j)| j.map(|j| j - b))
                .max()
                .unwrap_or(0),
            stop_zone: zone_entered.map_or(Value::Null, |at| stop_zone(at, log, replay)),
        };
        let by_frame: BTreeMap<u32, &TargetStep> = target.iter().map(|s| (s.frame, *s)).collect();
        let uplink_by_frame: BTreeMap<u32, &Command> =
            uplinks.commands.iter().map(|c| (c.frame, c)).collect();
        for h in host {
            let Some(t) = by_frame.get(&h.frame) else {
                r.frame_mismatches.push(h.frame);
                continue;
            };
            let action = u8::try_from(h.output.action).unwrap_or(u8::MAX);
            let up = uplink_by_frame.get(&h.frame);
            if up.is_some_and(|c| c.action == action) {
                r.actions_equal += 1;
            }
            let bits = |c: &Command| (c.action, c.v.to_bits(), c.w.to_bits());
            if up.is_some_and(|c| bits(c) == bits(&h.command)) {
                r.commands_equal += 1;
                r.uplink_commands_equal += 1;
            }
            let diff = t
                .logits
                .iter()
                .zip(h.output.logits())
                .map(|(a, b)| (f64::from(*a) - f64::from(*b)).abs())
                .fold(0.0, f64::max);
            r.logits_max_abs_diff = r.logits_max_abs_diff.max(diff);
            if t.logits.iter().map(|v| v.to_bits()).eq(h
                .output
                .logits()
                .iter()
                .map(|v| v.to_bits()))
            {
                r.logits_bit_identical += 1;
            }
            if r.first_difference.is_none() && up.map(|c| bits(c)) != Some(bits(&h.command)) {
                r.first_difference = Some(format!(
                    "frame {}: target command {:?}, host {:?}, logits max abs diff {diff:.3e}",
                    h.frame,
                    up.map(|c| (c.action, c.v, c.w)),
                    (h.command.action, h.command.v, h.command.w)
                ));
            }
        }
        for t in &target {
            if !host.iter().any(|h| h.frame == t.frame) {
                r.frame_mismatches.push(t.frame);
            }
        }
        r
    }

    /// Rounds (firmware milliseconds) the replay covered.
    pub fn rounds_replayed(&self) -> u32 {
        self.rounds_replayed
    }

    pub fn passed(&self) -> bool {
        self.host_steps > 0
            && self.target_steps == self.host_steps
            && self.frame_mismatches.is_empty()
            && self.actions_equal == self.host_steps
            && self.commands_equal == self.host_steps
            && self.supervised_target > 0
            && self.supervised_equal == self.supervised_target
            && self.supervised_equal == self.supervised_host
            && self.unanswered.is_empty()
    }

    fn cost(&self) -> (u64, u64, u64) {
        let mut v = self.step_cost.clone();
        v.sort_unstable();
        let med = v.get(v.len() / 2).copied().unwrap_or(0);
        (
            v.first().copied().unwrap_or(0),
            med,
            v.last().copied().unwrap_or(0),
        )
    }

    pub fn table(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let pct = |k: usize| 100.0 * k as f64 / self.host_steps.max(1) as f64;
        let _ = writeln!(
            s,
            "board {}, firmware footprint {}",
            self.board, self.footprint
        );
        let _ = writeln!(
            s,
            "{} frames sent ({} link bytes); stepped: {} on the target, {} in the host replay",
            self.steps_sent, self.bytes_sent, self.target_steps, self.host_steps
        );
        let _ = writeln!(
            s,
            "on-target actions equal to the host:           {:>6.2}% ({} of {})",
            pct(self.actions_equal),
            self.actions_equal,
            self.host_steps
        );
        let _ = writeln!(
            s,
            "supervised commands bit-identical to the host: {:>6.2}% ({} of {})",
            pct(self.commands_equal),
            self.commands_equal,
            self.host_steps
        );
        let _ = writeln!(
            s,
            "logits bit-identical: {} of {}; max abs difference {:.3e} (each side runs its own kernels: the sums round in a different order, and the Cortex-M int8 products take 15-bit activations)",
            self.logits_bit_identical, self.host_steps, self.logits_max_abs_diff
        );
        if let Some(d) = &self.first_difference {
            let _ = writeln!(s, "first difference: {d}");
        }
        let _ = writeln!(
            s,
            "supervised output over {} rounds (1 ms each): {} changes on the target, {} in the host replay, {} equal bit for bit",
            self.rounds_replayed, self.supervised_target, self.supervised_host, self.supervised_equal
        );
        let _ = writeln!(
            s,
            "steps below the supervisor: {} begun, out at most {} ms; rounds started late: {} (at most {} ms)",
            self.jobs, self.longest_job_ms, self.late_rounds, self.max_lateness_ms
        );
        if !self.stop_zone.is_null() {
            let _ = writeln!(s, "stop zone: {}", self.stop_zone);
        }
        if let Some(d) = &self.first_supervised_difference {
            let _ = writeln!(s, "first supervised difference: {d}");
        }
        if !self.frame_mismatches.is_empty() {
            let _ = writeln!(
                s,
                "frames stepped on one side only: {:?}",
                self.frame_mismatches
            );
        }
        if !self.unanswered.is_empty() {
            let _ = writeln!(
                s,
                "frames the firmware never answered: {:?}",
                self.unanswered
            );
        }
        let (lo, med, hi) = self.cost();
        let unit = if self.icount {
            "emulated instructions (QEMU -icount shift=0; not cycles)"
        } else {
            "ns of emulated SysTick time (host-speed dependent; use --icount)"
        };
        let _ = writeln!(
            s,
            "cost of the poll that stepped: min {lo} / median {med} / max {hi} {unit}"
        );
        let _ = writeln!(s, "deepest stack used: {} bytes", self.stack_high_water);
        let _ = writeln!(
            s,
            "uplink faults: {}; undecodable uplink frames: {}",
            if self.faults.is_empty() {
                "none".to_string()
            } else {
                self.faults.join(", ")
            },
            self.undecodable
        );
        let _ = writeln!(
            s,
            "\non-target vs host: {}",
            if self.passed() { "PASS" } else { "FAIL" }
        );
        s
    }

    pub fn json(&self) -> Value {
        let (lo, med, hi) = self.cost();
        json!({
            "board": self.board, "footprint": self.footprint,
            "frames_sent": self.steps_sent, "bytes_sent": self.bytes_sent,
            "target_steps": self.target_steps, "host_steps": self.host_steps,
            "actions_equal": self.actions_equal, "commands_equal": self.commands_equal,
            "logits_bit_identical": self.logits_bit_identical,
            "logits_max_abs_diff": self.logits_max_abs_diff,
            "rounds_replayed": self.rounds_replayed,
            "supervised_changes": {"target": self.supervised_target, "host": self.supervised_host,
                                   "equal": self.supervised_equal},
            "frame_mismatches": self.frame_mismatches, "unanswered": self.unanswered,
            "step_cost": {"unit": if self.icount { "instructions" } else { "virtual_ns" }, "min": lo, "median": med, "max": hi},
            "stack_high_water": self.stack_high_water,
            "faults": self.faults, "undecodable": self.undecodable,
            "late_rounds": self.late_rounds, "max_round_lateness_ms": self.max_lateness_ms,
            "late_round_ms": self.late_round_ms,
            "steps_begun": self.jobs, "longest_step_out_ms": self.longest_job_ms,
            "stop_zone": self.stop_zone,
            "on_target_pass": self.passed(),
        })
    }
}
