//! A model update over the link (wire schema 8): the host's `UpdateSender` paced by the
//! controller's `UpdateReport`s, the controller handing each update message to an
//! `update::Agent` over the board's storage between polls, the golden trace and the switch at
//! a step boundary. The old model keeps its session and episode throughout, and after a
//! refusal; packets lost both ways are recovered by the offsets the reports carry.

mod common;
#[path = "update_rig/mod.rs"]
mod rig;

use common::*;
use firmware_bridge::host::{LinkHost, UpdateOutcome, UpdateSender, UplinkReader};
use firmware_bridge::slots::record::{self, Stored};
use firmware_bridge::update::Agent;
use firmware_bridge::wire::{UpdateRefusal, UpdateReport, UpdateStage, Uplink};
use firmware_bridge::{Controller, Instant, Mode, Workspace};
use policy_core::{AlignedBuf, Model};

/// The controller's board: storage, record, the update agent, the key.
struct Board {
    flash: rig::SimFlash,
    stored: Stored,
    agent: Agent,
    public: [u8; 32],
    buffers: rig::Buffers,
}

/// What the exchange produced.
struct Run {
    outcome: Option<UpdateOutcome>,
    stages: Vec<UpdateStage>,
    /// Image switched to at a step boundary.
    switched: Option<firmware_bridge::slots::record::Image>,
    /// Packets lost (both ways) and begins resent after a silence.
    lost: usize,
    resends: usize,
}

/// Feeds `bytes` to the controller, taking each update message between polls, applying it
/// and framing its report into `uplink`.
fn pump(
    ctl: &mut Controller<'_, '_, '_>,
    scratch: &mut [f32],
    board: &mut Board,
    bytes: &[u8],
    ms: u64,
    uplink: &mut Vec<u8>,
) {
    let mut ws = Workspace::new(scratch);
    let mut rest = bytes;
    loop {
        let poll = ctl.poll_and_decide(&mut ws, rest, Instant::from_millis(ms));
        rest = &rest[poll.consumed..];
        let report = ctl.take_update().map(|msg| {
            board
                .agent
                .handle(msg, &mut board.flash, &mut board.stored, &board.public)
        });
        match report {
            Some(r) => send_up(ctl, r, uplink),
            None if rest.is_empty() => break,
            None => {}
        }
    }
}

fn send_up(ctl: &mut Controller<'_, '_, '_>, r: UpdateReport, uplink: &mut Vec<u8>) {
    let mut out = [0u8; firmware_bridge::control::UPLINK_FRAMED];
    let n = ctl.encode_uplink(&Uplink::Update(r), &mut out).unwrap();
    uplink.extend_from_slice(&out[..n]);
}

/// Runs an update of `bundle` against a controller over the factory model that is driving an
/// episode; every packet either way is lost with probability `loss`. Returns the outcome and
/// checks the old model drove throughout.
fn update_over_the_link(bundle: &rig::Bundle, loss: f32, seed: u64) -> (Run, Board) {
    let k = rig::key(1);
    let factory = rig::bundle(1, 5, &k);
    let (flash, stored) = rig::provisioned(&factory);
    let mut board = Board {
        flash,
        stored,
        agent: Agent::new(),
        public: k.verifying_key().to_bytes(),
        buffers: rig::Buffers::new(),
    };
    let old_blob = AlignedBuf::from_bytes(&factory.image);
    let old = Model::from_bytes(old_blob.as_bytes()).unwrap();
    let (mut scratch, mut hidden) = buffers(&old);
    let mut ctl = controller(&old, &mut hidden);
    let mut host = LinkHost::new();
    let mut uplink = Vec::new();
    let mut hello = host.hello(1, ModelId::of_model(&old)).unwrap();
    hello.extend(host.goal(1, 3.0, 0.0).unwrap());
    pump(&mut ctl, &mut scratch, &mut board, &hello, 0, &mut uplink);
    assert_eq!(ctl.mode(), Mode::Running);

    let payload = bundle.payload();
    let metadata = bundle.metadata();
    let mut sender = UpdateSender::new(&metadata, &bundle.signature, &payload)
        .with_chunk(1500)
        .with_window(3);
    let mut reader = UplinkReader::new();
    let mut rng = Rng::new(seed);
    let mut run = Run {
        outcome: None,
        stages: Vec::new(),
        switched: None,
        lost: 0,
        resends: 0,
    };
    let mut ms = 10;
    let mut silent = 0;
    for _round in 0..20_000 {
        let mut wire = host.heartbeat(ms as u32).unwrap();
        for p in sender.packets(&mut host).unwrap() {
            if rng.chance(loss) {
                run.lost += 1;
            } else {
                wire.extend(p);
            }
        }
        let mut up = Vec::new();
        pump(&mut ctl, &mut scratch, &mut board, &wire, ms, &mut up);
        // The step boundary (no step in flight in this rig): a verified image is confirmed.
        if let Some(c) =
            board
                .agent
                .confirm(&mut board.flash, &mut board.stored, board.buffers.lend())
        {
            for r in c.reports() {
                send_up(&mut ctl, r, &mut up);
            }
            run.switched = c.image;
        }
        assert_eq!(
            ctl.mode(),
            Mode::Running,
            "the old model stopped at {ms} ms"
        );
        assert_eq!(ctl.status().episode, 1);
        let mut heard = false;
        for r in reader.read(&up) {
            if rng.chance(loss) {
                run.lost += 1;
                continue;
            }
            if let Ok((_, Uplink::Update(r))) = r {
                heard = true;
                let (stage, _) = r.decoded().unwrap();
                if run.stages.last() != Some(&stage) {
                    run.stages.push(stage);
                }
                if let Some(o) = sender.on_report(&r) {
                    run.outcome = Some(o);
                }
            }
        }
        if run.outcome.is_some() {
            break;
        }
        silent = if heard { 0 } else { silent + 1 };
        if silent >= 3 {
            sender.resend();
            run.resends += 1;
            silent = 0;
        }
        ms += 10;
    }
    drop(ctl);
    (run, board)
}

#[test]
fn a_good_update_streams_while_the_old_model_drives_and_is_confirmed() {
    let new = rig::bundle(2, 6, &rig::key(1));
    let (run, mut board) = update_over_the_link(&new, 0.0, 1);
    assert_eq!(run.outcome, Some(UpdateOutcome::Confirmed { counter: 6 }));
    assert_eq!(
        run.stages,
        [
            UpdateStage::Receiving,
            UpdateStage::Verified,
            UpdateStage::TracePassed,
            UpdateStage::Confirmed
        ]
    );
    assert_eq!(run.switched, Some(rig::image_of(&new, 1)));
    assert_eq!(
        rig::reboot(&mut board.flash).active(),
        rig::image_of(&new, 1)
    );
}

#[test]
fn an_update_survives_packets_lost_both_ways() {
    let new = rig::bundle(2, 6, &rig::key(1));
    let (mut lost, mut resends) = (0, 0);
    for seed in 0..4 {
        let (run, mut board) = update_over_the_link(&new, 0.2, seed);
        lost += run.lost;
        resends += run.resends;
        assert_eq!(
            run.outcome,
            Some(UpdateOutcome::Confirmed { counter: 6 }),
            "seed {seed}"
        );
        assert!(run.lost > 0, "seed {seed}: nothing was lost");
        assert_eq!(
            rig::reboot(&mut board.flash).active(),
            rig::image_of(&new, 1)
        );
    }
    // Some losses were healed by a chunk's refusal naming the offset, some only by a
    // begin resent after a silence (a lost report, a lost finish).
    assert!(lost > 20 && resends > 0, "lost {lost}, resends {resends}");
}

#[test]
fn a_rollback_is_refused_over_the_link_and_the_old_model_keeps_driving() {
    let old = rig::bundle(2, 4, &rig::key(1));
    let (run, mut board) = update_over_the_link(&old, 0.0, 1);
    assert_eq!(
        run.outcome,
        Some(UpdateOutcome::Refused {
            reason: UpdateRefusal::Rollback,
            detail: 4
        })
    );
    assert_eq!(run.stages, [UpdateStage::Refused]);
    assert_eq!(run.switched, None);
    let factory = rig::bundle(1, 5, &rig::key(1));
    assert_eq!(
        record::read(&board.flash).unwrap().record.active,
        rig::image_of(&factory, 0)
    );
    assert_eq!(
        rig::reboot(&mut board.flash).active(),
        rig::image_of(&factory, 0)
    );
}

#[test]
fn a_failing_golden_trace_is_refused_over_the_link_after_verification() {
    let wrong = rig::wrong_trace_bundle(2, 3, 6, &rig::key(1));
    let (run, mut board) = update_over_the_link(&wrong, 0.0, 1);
    assert!(
        matches!(
            run.outcome,
            Some(UpdateOutcome::Refused {
                reason: UpdateRefusal::TraceActionDiffers | UpdateRefusal::TraceLogitOutside,
                ..
            })
        ),
        "{:?}",
        run.outcome
    );
    assert_eq!(
        run.stages,
        [
            UpdateStage::Receiving,
            UpdateStage::Verified,
            UpdateStage::Refused
        ]
    );
    assert_eq!(run.switched, None);
    let factory = rig::bundle(1, 5, &rig::key(1));
    let boot = rig::reboot(&mut board.flash);
    assert_eq!(boot.active(), rig::image_of(&factory, 0));
    assert_eq!(boot.stored.record.installed_counter, 5);
}

#[test]
fn another_key_is_refused_over_the_link() {
    let forged = rig::bundle(2, 6, &rig::key(9));
    let (run, _) = update_over_the_link(&forged, 0.0, 1);
    assert_eq!(
        run.outcome,
        Some(UpdateOutcome::Refused {
            reason: UpdateRefusal::BadSignature,
            detail: 0
        })
    );
}

/// Two update messages in one read: the second waits in the receiver until the first is
/// taken, so neither is lost and the inbox is never overwritten.
#[test]
fn a_second_update_message_waits_until_the_first_is_taken() {
    let blob = random_blob(&cap(), 3, 0.0);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let (mut scratch, mut hidden) = buffers(&model);
    let mut ctl = controller(&model, &mut hidden);
    let mut host = LinkHost::new();
    let mut bytes = host.hello(1, ModelId::of_model(&model)).unwrap();
    bytes.extend(host.update_chunk(0, &[1, 2, 3]).unwrap());
    bytes.extend(host.update_chunk(3, &[4, 5]).unwrap());
    bytes.extend(host.update_finish().unwrap());
    let mut ws = Workspace::new(&mut scratch);
    let mut rest = &bytes[..];
    let mut taken = Vec::new();
    for _ in 0..10 {
        let poll = ctl.poll_and_decide(&mut ws, rest, Instant::from_millis(0));
        rest = &rest[poll.consumed..];
        match ctl.take_update() {
            Some(firmware_bridge::UpdateMsg::Chunk { offset, data }) => {
                taken.push((offset, data.to_vec()))
            }
            Some(firmware_bridge::UpdateMsg::Finish) => taken.push((u32::MAX, Vec::new())),
            Some(other) => panic!("{other:?}"),
            None => {}
        }
    }
    assert!(rest.is_empty());
    assert_eq!(
        taken,
        [(0, vec![1, 2, 3]), (3, vec![4, 5]), (u32::MAX, vec![])]
    );
    assert_eq!(ctl.counters().malformed, 0);
}
