//! The replay against firmware/src/session.rs's loop run on the host, with the link's bytes
//! arriving at uneven times: the log it writes must replay to the same steps and the same
//! supervised output, bit for bit, and a log whose polls do not follow from its rounds' bytes
//! must be refused.

use firmware_bridge::wire::{Downlink, FeatureChunk, LidarSummary, LIDAR_NO_RETURN, LIDAR_SECTORS};
use firmware_bridge::{Controller, Instant, ModelId, StepJob, SupervisorConfig, Workspace};
use policy_core::{AlignedBuf, Config, Model, Projector};
use test_support::{small_agent, Init, Rng};

use super::{progressed, replay, PollLog};
use crate::error::HilError;
use crate::run_error::RunError;

fn config() -> Config {
    let score = policy_core::AttentionScore::Dot;
    small_agent(Projector::PureAttention { queries: 4, score }, 16, 32)
}

fn blob() -> AlignedBuf {
    let init = Init {
        f16_gain: 2.0,
        f32_bound: Some(0.5),
        stop_bias: -4.0,
    };
    AlignedBuf::from_bytes(&test_support::random_blob(&config(), 3, &init))
}

/// A session's bytes, as `hil` sends them, cut into the pieces that arrive together: each
/// piece with the millisecond it arrives at. Keepalives stop for a while now and then, so the
/// watchdog fires and the limiter ramps both ways.
fn session(model: &Model<'_>, frames: u32, seed: u64) -> Vec<(u32, Vec<u8>)> {
    let c = model.config();
    let mut host = firmware_bridge::host::LinkHost::new();
    let mut rng = Rng::new(seed);
    let mut bytes = vec![0u8];
    bytes.extend(host.hello(1, ModelId::of_model(model)).unwrap());
    bytes.extend(host.goal(1, 5.0, 0.3).unwrap());
    let clear = LidarSummary {
        ranges_mm: [LIDAR_NO_RETURN; LIDAR_SECTORS],
    };
    let mut pieces = Vec::new();
    let mut ms = 3u32;
    for frame in 0..frames {
        let odom = [0.1 * frame as f32, 0.0, 0.0, 0.4, 0.0];
        bytes.extend(host.odometry(odom).unwrap());
        bytes.extend(host.lidar(clear).unwrap());
        bytes.extend(host.heartbeat(ms).unwrap());
        let features: Vec<u8> = (0..c.tokens * c.embed_dim)
            .flat_map(|_| half::f16::from_f32(rng.symmetric(1.0)).to_le_bytes())
            .collect();
        let chunk_bytes = 2 * c.embed_dim * 4;
        let count = features.len().div_ceil(chunk_bytes) as u16;
        for (index, data) in (0..count).zip(features.chunks(chunk_bytes)) {
            let chunk = FeatureChunk {
                frame,
                index,
                count,
                data,
            };
            bytes.extend(host.send(&Downlink::FeatureChunk(chunk)).unwrap());
        }
        // The frame's bytes trickle in: 0 to 40 bytes a millisecond, as QEMU's UART delivers.
        let mut at = 0;
        while at < bytes.len() {
            let n = rng.below(41).min(bytes.len() - at);
            pieces.push((ms, bytes[at..at + n].to_vec()));
            at += n;
            ms += 1;
        }
        bytes.clear();
        // A pause: sometimes past the odometry deadline (200 ms), so the robot is stopped.
        ms += if rng.chance(0.3) { 250 } else { 30 };
    }
    pieces.push((ms + 400, Vec::new()));
    pieces
}

/// firmware/src/session.rs and log.rs on the host. A round takes the bytes that arrived
/// before it; `refill_mid_round` also hands each poll after the first the next millisecond's
/// bytes early, as the firmware did when it refilled before every poll. A step begun at a
/// round is handed back `step_ms` rounds later (as thread mode finishes it below the rounds).
fn firmware(
    model: &Model<'_>,
    pieces: &[(u32, Vec<u8>)],
    refill_mid_round: bool,
    step_ms: u32,
) -> Vec<u8> {
    let req = model.requirements();
    let mut scratch = vec![0f32; req.scratch_f32];
    let mut step_scratch = vec![0f32; req.scratch_f32];
    let mut hidden = vec![0f32; req.hidden_f32];
    let mut step_hidden = vec![0f32; req.hidden_f32];
    let mut input = vec![0f32; StepJob::input_f32(model)];
    let mut ctl = Controller::new(model, &mut hidden, SupervisorConfig::default()).unwrap();
    let mut job = StepJob::new(model, &mut step_hidden, &mut input).unwrap();
    let mut ready_at: Option<u32> = None;
    let mut stepped = None;
    let last = pieces.last().map_or(0, |p| p.0);
    let mut arriving = pieces.iter().peekable();
    let mut pending: Vec<u8> = Vec::new();
    let mut log = vec![b'B'];
    log.extend(0u32.to_le_bytes());
    let mut logged: Option<(u32, u32, u16)> = None;
    let (mut ms, mut consumed, mut polls) = (0u32, 0u32, 0u32);
    let mut in_round = false;
    while ms <= last {
        let mut ws = Workspace::new(&mut scratch);
        loop {
            if !in_round {
                in_round = true;
                (consumed, polls) = (0, 0);
                while let Some((_, b)) = arriving.next_if(|p| p.0 <= ms) {
                    pending.extend(b);
                }
                if ready_at.is_some_and(|t| t <= ms) {
                    ready_at = None;
                    job.run(model, &mut step_scratch);
                    stepped = ctl.finish(&mut job, Instant::from_millis(u64::from(ms)));
                    log.push(b'J');
                    log.extend(ms.to_le_bytes());
                }
            } else if refill_mid_round {
                if let Some((_, b)) = arriving.next_if(|p| p.0 == ms + 1) {
                    pending.extend(b);
                }
            }
            let now = Instant::from_millis(u64::from(ms));
            let p = ctl.poll(&mut ws, &pending, now);
            pending.drain(..p.consumed);
            consumed += p.consumed as u32;
            if let Some(step) = stepped.take() {
                log.push(b'S');
                for v in [ms, p.command.frame] {
                    log.extend(v.to_le_bytes());
                }
                log.extend(0u64.to_le_bytes());
                log.extend(0u32.to_le_bytes());
                log.push(step.logits().len() as u8);
                for v in step.logits() {
                    log.extend(v.to_le_bytes());
                }
            }
            let began = p.due.is_some_and(|d| ctl.begin(&mut ws, &d, &mut job, now));
            if began {
                ready_at = Some(ms + step_ms);
            }
            let spent = ws.is_spent();
            if progressed(&p, began, spent) {
                polls += 1;
            } else {
                if polls > 0 {
                    log.push(b'P');
                    for v in [ms, consumed, polls] {
                        log.extend(v.to_le_bytes());
                    }
                }
                let end = (p.command.v.to_bits(), p.command.w.to_bits(), p.faults.0);
                if logged != Some(end) {
                    log.push(b'C');
                    log.extend(ms.to_le_bytes());
                    log.extend(p.command.v.to_le_bytes());
                    log.extend(p.command.w.to_le_bytes());
                    log.extend(p.faults.0.to_le_bytes());
                    logged = Some(end);
                }
                in_round = false;
                ms += 1;
                if ms > last {
                    break;
                }
            }
            if spent {
                break;
            }
        }
    }
    log
}

/// How long the simulated firmware's step takes, in rounds.
const STEP_MS: u32 = 40;

#[test]
fn the_replay_recomputes_the_firmware_timeline_bit_for_bit() {
    let blob = blob();
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    // Steps handed back in the round they began (0), and most of a period later (300 ms).
    for (seed, step_ms) in [(1, 0), (2, STEP_MS), (3, 300)] {
        // Frames come faster than the 3 Hz decisions: many are superseded, so 40 of them.
        let pieces = session(&model, 40, seed);
        let stream: Vec<u8> = pieces.iter().flat_map(|p| p.1.clone()).collect();
        let log = PollLog::parse(&firmware(&model, &pieces, false, step_ms)).unwrap();
        assert_eq!(
            log.handed_back.len(),
            log.steps.len() + dropped_results(&log),
            "seed {seed}"
        );
        let host = replay(&model, &stream, &log).unwrap();
        assert!(
            log.steps.len() >= 10,
            "seed {seed}: {} steps",
            log.steps.len()
        );
        assert_eq!(host.steps.len(), log.steps.len(), "seed {seed}");
        for (h, t) in host.steps.iter().zip(&log.steps) {
            assert_eq!((h.ms, h.frame), (t.ms, t.frame), "seed {seed}");
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(h.output.logits()), bits(&t.logits), "seed {seed}");
        }
        // Ramps up, stops on stale odometry, ramps again: many changes, all the same.
        assert!(
            log.supervised.len() > 100,
            "seed {seed}: {}",
            log.supervised.len()
        );
        assert!(log.supervised.iter().any(|s| s.faults != 0 && s.ms > 100));
        assert!(log.supervised.iter().any(|s| s.v > 0.0));
        assert_eq!(host.supervised.len(), log.supervised.len(), "seed {seed}");
        for (h, t) in host.supervised.iter().zip(&log.supervised) {
            assert!(h.same_bits(t), "seed {seed}: host {h:?}, target {t:?}");
        }
        assert_eq!(Some(host.rounds), log.complete_until.map(|m| m + 1));
    }
}

/// Steps handed back whose result did not apply (no `S` in the round of their `J`).
fn dropped_results(log: &PollLog) -> usize {
    let applied: std::collections::BTreeSet<u32> = log.steps.iter().map(|s| s.ms).collect();
    log.handed_back
        .iter()
        .filter(|ms| !applied.contains(ms))
        .count()
}

#[test]
fn polls_that_took_bytes_arriving_mid_round_are_refused() {
    let blob = blob();
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let pieces = session(&model, 6, 7);
    let stream: Vec<u8> = pieces.iter().flat_map(|p| p.1.clone()).collect();
    let log = PollLog::parse(&firmware(&model, &pieces, true, STEP_MS)).unwrap();
    match replay(&model, &stream, &log) {
        Err(RunError::Hil(HilError::ReplayDiverged { firmware, host, .. })) => {
            assert_ne!(firmware, host);
        }
        other => panic!("expected a divergence, got {:?}", other.map(|r| r.rounds)),
    }
}

#[test]
fn a_log_cut_anywhere_replays_its_complete_rounds() {
    let blob = blob();
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let pieces = session(&model, 3, 11);
    let stream: Vec<u8> = pieces.iter().flat_map(|p| p.1.clone()).collect();
    let bytes = firmware(&model, &pieces, false, STEP_MS);
    let full = replay(&model, &stream, &PollLog::parse(&bytes).unwrap()).unwrap();
    // Every cut in the records of the last frame and its ramp down.
    let from = bytes.len().saturating_sub(1500);
    for cut in from..bytes.len() {
        let (log, whole) = PollLog::parse_whole(&bytes[..cut]).unwrap();
        // The whole records end before the cut, hold all that was read, and a reader that
        // keeps the rest reads on to the same log as one that read it all at once.
        assert!(whole <= cut, "cut {cut}");
        assert_eq!(PollLog::parse(&bytes[..whole]).unwrap(), log, "cut {cut}");
        let (rest, _) = PollLog::parse_whole(&bytes[whole..]).unwrap();
        assert_eq!(
            log.supervised.len() + rest.supervised.len(),
            PollLog::parse(&bytes).unwrap().supervised.len(),
            "cut {cut}"
        );
        let host = replay(&model, &stream, &log).unwrap();
        assert!(host.supervised.len() <= full.supervised.len(), "cut {cut}");
        let covered = log
            .supervised
            .iter()
            .filter(|s| log.complete_until.is_some_and(|last| s.ms <= last));
        assert!(
            covered.zip(&host.supervised).all(|(t, h)| t.same_bits(h)),
            "cut {cut}"
        );
        assert!(
            host.supervised
                .iter()
                .zip(&full.supervised)
                .all(|(a, b)| a.same_bits(b)),
            "cut {cut}"
        );
    }
}

#[test]
fn a_log_from_an_older_firmware_is_named_as_such() {
    let mut b = vec![b'B'];
    b.extend(7u32.to_le_bytes());
    b.push(b'R');
    b.extend([0; 8]);
    assert!(matches!(
        PollLog::parse(&b),
        Err(HilError::PollLogOutdated { at: 5 })
    ));
    assert!(matches!(
        PollLog::parse(&[b'B', 0, 0, 0, 0, b'x']),
        Err(HilError::PollLogTag { tag: b'x', at: 5 })
    ));
}
