//! Property tests of the receiving side: arbitrary bytes never panic and never move the robot;
//! every message survives encode -> frame -> unframe -> parse; a corrupted packet is refused;
//! every uplink code byte decodes to its variant or is refused by name.

mod common;

use common::*;
use firmware_bridge::encoder::MAX_FRAMED;
use firmware_bridge::framing::{Accumulator, Fed};
use firmware_bridge::host::LinkHost;
use firmware_bridge::link::{Received, Receiver};
use firmware_bridge::wire::{
    AnchoredGoal, Downlink, DropReason, FaultCode, FeatureChunk, Goal, Heartbeat, LidarSummary,
    LinkCounters, Mode, Odometry, Packet, Status, StepErrorKind, Stop, UpdateBegin, UpdateChunk,
    UpdateRefusal, UpdateReport, UpdateStage, Uplink, WireError, MAX_FRAME, UPDATE_METADATA_LEN,
    UPDATE_SIGNATURE_LEN,
};
use firmware_bridge::{Controller, HostEncoder, Instant, SupervisorConfig, Workspace};
use policy_core::{AlignedBuf, Model};
use proptest::prelude::*;
use std::sync::OnceLock;

fn blob() -> &'static AlignedBuf {
    static BLOB: OnceLock<AlignedBuf> = OnceLock::new();
    BLOB.get_or_init(|| random_blob(&cap(), 3, 0.0))
}

/// Feeds `bytes` in `split`-sized pieces, a poll per piece at 10 ms steps, optionally after a
/// valid session prefix (hello, goal, odometry, lidar, heartbeat); returns whether any poll
/// stepped the policy or commanded motion.
fn feed(prefix: bool, bytes: &[u8], split: usize) -> bool {
    let model = Model::from_bytes(blob().as_bytes()).unwrap();
    let req = model.requirements();
    let mut scratch = vec![0.0; req.scratch_f32];
    let mut hidden = vec![0.0; req.hidden_f32];
    let mut ctl = Controller::new(&model, &mut hidden, SupervisorConfig::default()).unwrap();
    let mut input = Vec::new();
    if prefix {
        let mut host = LinkHost::new();
        input.extend(host.hello(1, ModelId::of_model(&model)).unwrap());
        input.extend(host.goal(1, 2.5, 0.1).unwrap());
        input.extend(host.odometry(Odometry::default()).unwrap());
        input.extend(host.lidar(clear_scan()).unwrap());
        input.extend(host.heartbeat(0).unwrap());
    }
    let mut moved = false;
    let mut now = 0;
    let pieces: Vec<Vec<u8>> = std::iter::once(std::mem::take(&mut input))
        .chain(bytes.chunks(split.max(1)).map(<[u8]>::to_vec))
        .collect();
    let mut cursor = 0;
    let mut piece = 0;
    'outer: loop {
        let mut ws = Workspace::new(&mut scratch);
        while !ws.is_spent() {
            let Some(bytes) = pieces.get(piece) else {
                break 'outer;
            };
            let p = ctl.poll_and_decide(&mut ws, &bytes[cursor..], Instant::from_millis(now));
            cursor += p.consumed;
            moved |= p.stepped.is_some() || p.command.v != 0.0 || p.command.w != 0.0;
            assert!(p.command.v.is_finite() && p.command.w.is_finite());
            if cursor == bytes.len() {
                piece += 1;
                cursor = 0;
                now += 10;
            }
        }
    }
    moved
}

fn arb_downlink() -> impl Strategy<Value = (u8, Vec<u8>, [f32; 5], [u16; 16], u32, u16, u16)> {
    (
        0u8..11,
        proptest::collection::vec(any::<u8>(), 1..200).prop_map(|mut v| {
            if v.len() % 2 == 1 {
                v.pop();
            }
            if v.is_empty() {
                v.extend([1, 2]);
            }
            v
        }),
        proptest::array::uniform5(-100.0f32..100.0),
        proptest::array::uniform16(any::<u16>()),
        any::<u32>(),
        1u16..64,
        any::<u16>(),
    )
}

/// One downlink message of each kind from `arb_downlink`'s draw.
fn sample_message(
    kind: u8,
    data: &[u8],
    f: [f32; 5],
    ranges: [u16; 16],
    frame: u32,
    count: u16,
    index: u16,
) -> Downlink<'_> {
    match kind {
        0 => Downlink::FeatureChunk(FeatureChunk {
            frame,
            index: index % count,
            count,
            data,
        }),
        1 => Downlink::Odometry(Odometry {
            seq: frame,
            x: f[0],
            y: f[1],
            theta: f[2],
            v: f[3],
            w: f[4],
        }),
        2 => Downlink::Goal(Goal {
            episode: frame,
            r: f[0].abs(),
            phi: f[1],
        }),
        3 => Downlink::Lidar(LidarSummary { ranges_mm: ranges }),
        4 => Downlink::Heartbeat(Heartbeat {
            host_time_ms: frame,
        }),
        5 => Downlink::AnchoredGoal(AnchoredGoal {
            episode: frame,
            r: f[0].abs(),
            phi: f[1],
            start_x: f[2],
            start_y: f[3],
            start_theta: f[4],
        }),
        6 => Downlink::Stop(Stop { episode: frame }),
        // Schema 8: an update's begin (metadata and signature drawn from `data`, cycled to
        // their fixed lengths), a chunk, the finish.
        7 => {
            let n = UPDATE_METADATA_LEN + UPDATE_SIGNATURE_LEN;
            let both: &'static [u8] =
                Box::leak(data.iter().cycle().take(n).copied().collect::<Box<[u8]>>());
            let (metadata, signature) = both.split_at(UPDATE_METADATA_LEN);
            Downlink::UpdateBegin(UpdateBegin {
                metadata,
                signature,
            })
        }
        8 => Downlink::UpdateChunk(UpdateChunk {
            offset: frame,
            data,
        }),
        9 => Downlink::UpdateFinish,
        _ => Downlink::Hello(firmware_bridge::wire::Hello::new(
            frame,
            ModelId::of(&frame.to_le_bytes()),
        )),
    }
}

/// The fuzzer's case: a heartbeat whose time is spelled in two bytes instead of one decodes
/// to the same message, and is refused naming the byte where it leaves the canonical form;
/// so are an over-long chunk length and an over-long uplink field.
#[test]
fn over_long_varints_are_refused_naming_the_byte() {
    let mut out = [0u8; 64];
    let n = Downlink::Heartbeat(Heartbeat { host_time_ms: 5 })
        .emit(&mut out)
        .unwrap();
    assert_eq!(&out[..n], &[6, 5]);
    assert_eq!(
        Downlink::parse(&[6, 0x85, 0x00]),
        Err(WireError::NonCanonical { offset: 1 })
    );
    let err = Downlink::parse(&[6, 0x85, 0x80, 0x00]).unwrap_err();
    assert_eq!(err, WireError::NonCanonical { offset: 1 });
    assert!(err.to_string().contains("byte 1"), "{err}");

    let chunk = Downlink::FeatureChunk(FeatureChunk {
        frame: 1,
        index: 0,
        count: 1,
        data: &[1, 2],
    });
    let n = chunk.emit(&mut out).unwrap();
    assert_eq!(&out[..n], &[1, 1, 0, 1, 2, 1, 2]);
    assert_eq!(
        Downlink::parse(&[1, 1, 0, 1, 0x82, 0x00, 1, 2]),
        Err(WireError::NonCanonical { offset: 4 })
    );

    let status = Uplink::Status(Status {
        mode: Mode::ALL[0].into(),
        faults: 3,
        session: 1,
        episode: 2,
        counters: LinkCounters::default(),
    });
    let n = status.emit(&mut out).unwrap();
    let mut long = out[..n].to_vec();
    long[2] |= 0x80;
    long.insert(3, 0);
    assert_eq!(long[2], 0x83, "the faults field");
    assert_eq!(
        Uplink::parse(&long),
        Err(WireError::NonCanonical { offset: 2 })
    );
}

/// Every byte value: a variant that encodes back to the same byte, or `UnknownCode` naming
/// the field. Exhaustive over all 256 values, for each code.
#[test]
fn every_code_byte_decodes_or_is_refused_by_name() {
    fn check<T>(field: &'static str, all: &[T])
    where
        T: TryFrom<u8, Error = WireError> + Into<u8> + Copy + PartialEq + std::fmt::Debug,
    {
        let mut decoded = 0;
        for b in 0..=u8::MAX {
            match T::try_from(b) {
                Ok(v) => {
                    assert_eq!(v.into(), b, "{field} {b}");
                    assert!(all.contains(&v));
                    decoded += 1;
                }
                Err(e) => assert_eq!(e, WireError::UnknownCode { field, code: b }),
            }
        }
        assert_eq!(decoded, all.len(), "{field}: every variant has one code");
    }
    check::<Mode>("status.mode", Mode::ALL);
    check::<DropReason>("fault.reason", DropReason::ALL);
    check::<StepErrorKind>("fault.refusal", StepErrorKind::ALL);
    check::<UpdateStage>("update.stage", UpdateStage::ALL);
    check::<UpdateRefusal>("update.refusal", UpdateRefusal::ALL);
}

/// An update's begin is exactly the metadata's and the signature's lengths, a chunk 1 to
/// `MAX_UPDATE_CHUNK_BYTES` bytes: anything else is refused on both ends by field.
#[test]
fn update_messages_of_the_wrong_size_are_refused_by_field() {
    use firmware_bridge::wire::MAX_UPDATE_CHUNK_BYTES;
    let mut out = vec![0u8; 8192];
    let big = vec![7u8; MAX_UPDATE_CHUNK_BYTES + 1];
    let meta = [1u8; UPDATE_METADATA_LEN + 1];
    let sig = [2u8; UPDATE_SIGNATURE_LEN + 1];
    let cases = [
        (
            Downlink::UpdateBegin(UpdateBegin {
                metadata: &meta[..UPDATE_METADATA_LEN - 1],
                signature: &sig[..UPDATE_SIGNATURE_LEN],
            }),
            "update.metadata",
        ),
        (
            Downlink::UpdateBegin(UpdateBegin {
                metadata: &meta[..UPDATE_METADATA_LEN],
                signature: &sig,
            }),
            "update.signature",
        ),
        (
            Downlink::UpdateChunk(UpdateChunk {
                offset: 0,
                data: &[],
            }),
            "update.data",
        ),
    ];
    for (msg, field) in cases {
        assert_eq!(msg.emit(&mut out), Err(WireError::BadField { field }));
        let n = postcard::to_slice(&msg, &mut out).unwrap().len();
        assert_eq!(
            Downlink::parse(&out[..n]),
            Err(WireError::BadField { field })
        );
    }
    let msg = Downlink::UpdateChunk(UpdateChunk {
        offset: 0,
        data: &big,
    });
    assert!(matches!(
        msg.emit(&mut out),
        Err(WireError::PayloadTooLarge {
            field: "update.data",
            ..
        })
    ));
    let full = Downlink::UpdateChunk(UpdateChunk {
        offset: u32::MAX,
        data: &big[..MAX_UPDATE_CHUNK_BYTES],
    });
    let n = full.emit(&mut out).unwrap();
    assert_eq!(Downlink::parse(&out[..n]), Ok(full));
    // The appended variants keep every older tag: Stop is 10, the update's 11, 12, 13.
    assert_eq!(Downlink::UpdateFinish.emit(&mut out), Ok(1));
    assert_eq!(out[0], 13);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn uplink_codes_are_validated_on_decode(
        mode in any::<u8>(),
        reason in any::<u8>(),
        refusal in any::<u8>(),
        frame in any::<u32>(),
        faults in any::<u16>(),
    ) {
        // Emitted raw (postcard straight), so that invalid codes reach the decoder.
        let raw = |msg: &Uplink| {
            let mut out = [0u8; 128];
            let n = postcard::to_slice(msg, &mut out).unwrap().len();
            out[..n].to_vec()
        };
        let status = Uplink::Status(Status { mode, faults, session: frame, episode: frame ^ 1, counters: LinkCounters::default() });
        match Uplink::parse(&raw(&status)) {
            Ok(m) => {
                prop_assert_eq!(m, status);
                prop_assert!(Mode::try_from(mode).is_ok());
            }
            Err(e) => prop_assert_eq!(e, WireError::UnknownCode { field: "status.mode", code: mode }),
        }
        let fault = Uplink::Fault(FaultCode::FrameDropped { frame, reason, refusal });
        let valid = match DropReason::try_from(reason) {
            Ok(DropReason::Refused) => StepErrorKind::try_from(refusal).is_ok(),
            Ok(_) => refusal == 0,
            Err(_) => false,
        };
        let parsed = Uplink::parse(&raw(&fault));
        prop_assert_eq!(parsed.is_ok(), valid, "{:?}", parsed);
        let mut out = [0u8; 128];
        prop_assert_eq!(fault.emit(&mut out).is_ok(), valid, "emit refuses what parse refuses");
        if let Ok(m) = parsed {
            prop_assert_eq!(m, fault);
        }
        // Schema 8: an update report's stage, and a refusal code exactly when refused.
        let report = Uplink::Update(UpdateReport { stage: mode, next: frame, refusal, detail: frame ^ 7 });
        let valid = match UpdateStage::try_from(mode) {
            Ok(UpdateStage::Refused) => UpdateRefusal::try_from(refusal).is_ok(),
            Ok(_) => refusal == 0,
            Err(_) => false,
        };
        let parsed = Uplink::parse(&raw(&report));
        prop_assert_eq!(parsed.is_ok(), valid, "{:?}", parsed);
        prop_assert_eq!(report.emit(&mut out).is_ok(), valid, "emit refuses what parse refuses");
        if let Ok(m) = parsed {
            prop_assert_eq!(m, report);
        }
    }

    #[test]
    fn arbitrary_uplink_bodies_parse_without_panic(
        bytes in proptest::collection::vec(any::<u8>(), 0..120),
    ) {
        if let Ok(msg) = Uplink::parse(&bytes) {
            // Whatever parses is the canonical encoding: emit writes the same bytes.
            let mut out = vec![0u8; 200];
            let n = msg.emit(&mut out).unwrap();
            prop_assert_eq!(&out[..n], &bytes[..]);
        }
    }

    #[test]
    fn arbitrary_bytes_never_move_a_fresh_controller(
        bytes in proptest::collection::vec(any::<u8>(), 0..3000),
        split in 1usize..600,
    ) {
        prop_assert!(!feed(false, &bytes, split));
    }

    #[test]
    fn arbitrary_bytes_never_step_an_open_session(
        bytes in proptest::collection::vec(any::<u8>(), 0..3000),
        split in 1usize..600,
    ) {
        prop_assert!(!feed(true, &bytes, split));
    }

    #[test]
    fn arbitrary_bodies_with_a_valid_crc_never_step(
        bodies in proptest::collection::vec(proptest::collection::vec(any::<u8>(), 0..80), 1..40),
    ) {
        // Packets that pass the CRC but carry arbitrary postcard bodies: whatever decodes is
        // handled (odd chunks, goals, scans...), and still no frame is stepped.
        let mut wire = Vec::new();
        let mut packet = vec![0u8; 200];
        let mut framed = vec![0u8; 400];
        for (seq, body) in bodies.iter().enumerate() {
            let n = Packet::emit(seq as u32 + 100, &mut packet, |out| {
                out[..body.len()].copy_from_slice(body);
                Ok(body.len())
            })
            .unwrap();
            let m = firmware_bridge::framing::encode(&packet[..n], &mut framed).unwrap();
            wire.extend_from_slice(&framed[..m]);
        }
        prop_assert!(!feed(true, &wire, 97));
    }

    #[test]
    fn arbitrary_message_bodies_parse_without_panic(
        bytes in proptest::collection::vec(any::<u8>(), 0..300),
    ) {
        downlink_reemits_itself(&bytes);
        let _ = Packet::new_checked(&bytes);
    }

    /// Every byte below 0x80 spelled over-long (`b | 0x80, 0x00` is `b` as a varint): where it
    /// ended a varint (the variant tag, an integer, a length) the message decodes to the same
    /// value and is refused as non-canonical; anywhere else it fails to decode. Never accepted.
    #[test]
    fn an_over_long_varint_anywhere_is_refused(
        (kind, data, f, ranges, frame, count, index) in arb_downlink(),
    ) {
        let msg = sample_message(kind, &data, f, ranges, frame, count, index);
        let mut out = vec![0u8; 400];
        let n = msg.emit(&mut out).unwrap();
        let canonical = &out[..n];
        for at in (0..n).filter(|&i| canonical[i] < 0x80) {
            let mut long = canonical[..at].to_vec();
            long.extend([canonical[at] | 0x80, 0x00]);
            long.extend(&canonical[at + 1..]);
            match Downlink::parse(&long) {
                Ok(m) => prop_assert!(false, "byte {} over-long accepted as {:?}", at, m),
                Err(WireError::NonCanonical { offset }) => prop_assert!(offset <= at),
                Err(_) => {}
            }
        }
        // The variant tag is always a varint: its over-long form decodes, and is refused there.
        let mut long = vec![canonical[0] | 0x80, 0x00];
        long.extend(&canonical[1..]);
        prop_assert_eq!(Downlink::parse(&long), Err(WireError::NonCanonical { offset: 0 }));
    }

    #[test]
    fn messages_survive_the_link(
        (kind, data, f, ranges, frame, count, index) in arb_downlink(),
    ) {
        let msg = sample_message(kind, &data, f, ranges, frame, count, index);
        let mut enc = HostEncoder::new();
        let mut out = vec![0u8; MAX_FRAMED];
        let n = enc.encode(&msg, &mut out).unwrap();
        let mut acc = Accumulator::<MAX_FRAME>::new();
        prop_assert_eq!(acc.feed(&out[..n]), (n, Fed::Frame));
        let p = Packet::new_checked(acc.frame().unwrap()).unwrap();
        prop_assert_eq!(p.seq(), 0);
        prop_assert_eq!(Downlink::parse(p.message()).unwrap(), msg);
    }

    #[test]
    fn a_corrupted_packet_is_refused(
        (_, data, _, _, frame, count, index) in arb_downlink(),
        at in any::<usize>(),
        bit in 0u8..8,
    ) {
        let mut host = LinkHost::new();
        let hello = host.hello(9, ModelId::of(b"1234")).unwrap();
        let chunk = Downlink::FeatureChunk(FeatureChunk { frame, index: index % count, count, data: &data });
        let mut packet = host.send(&chunk).unwrap();
        let at = at % packet.len();
        packet[at] ^= 1 << bit;
        let mut rx = Receiver::new(ModelId::of(b"1234"));
        let (_, r) = rx.poll(&hello);
        let opened = matches!(r, Received::Message { .. });
        prop_assert!(opened);
        let mut rest: &[u8] = &packet;
        while !rest.is_empty() {
            let (n, r) = rx.poll(rest);
            let accepted = matches!(r, Received::Message { .. });
            prop_assert!(!accepted, "corruption accepted");
            rest = &rest[n..];
        }
    }
}

#[test]
fn goals_carry_their_episode_id_first_and_the_anchored_goal_keeps_variant_8() {
    // postcard's variant index is the first byte, then the episode id (schema 5) as a varint.
    let mut out = [0u8; 64];
    let n = Downlink::Goal(Goal {
        episode: 300,
        r: 2.5,
        phi: 0.1,
    })
    .emit(&mut out)
    .unwrap();
    assert_eq!(out[0], 4);
    let mut want = vec![4u8, 0xAC, 0x02];
    want.extend(2.5f32.to_le_bytes());
    want.extend(0.1f32.to_le_bytes());
    assert_eq!(&out[..n], &want[..]);
    let anchored = AnchoredGoal {
        episode: 1,
        r: 2.5,
        phi: 0.1,
        start_x: -3.0,
        start_y: 4.0,
        start_theta: 1.5,
    };
    let n = Downlink::AnchoredGoal(anchored).emit(&mut out).unwrap();
    assert_eq!((out[0], n), (8, 1 + 1 + 5 * 4));
    assert_eq!(
        Downlink::parse(&out[..n]),
        Ok(Downlink::AnchoredGoal(anchored))
    );
}

#[test]
fn an_anchored_goal_with_a_bad_field_is_refused_by_name() {
    let good = AnchoredGoal {
        episode: 1,
        r: 2.5,
        phi: 0.1,
        start_x: -3.0,
        start_y: 4.0,
        start_theta: 1.5,
    };
    let cases = [
        (
            AnchoredGoal {
                start_theta: f32::NAN,
                ..good
            },
            WireError::NonFinite {
                field: "anchored_goal.start",
            },
        ),
        (
            AnchoredGoal {
                phi: f32::INFINITY,
                ..good
            },
            WireError::NonFinite {
                field: "anchored_goal",
            },
        ),
        (
            AnchoredGoal { r: -1.0, ..good },
            WireError::BadField {
                field: "anchored_goal.r",
            },
        ),
    ];
    let mut out = [0u8; 64];
    for (bad, err) in cases {
        assert_eq!(Downlink::AnchoredGoal(bad).emit(&mut out), Err(err));
        // The same bytes, hand-encoded, are refused on parse as well.
        let mut body = vec![8u8, 1];
        for v in [bad.r, bad.phi, bad.start_x, bad.start_y, bad.start_theta] {
            body.extend(v.to_le_bytes());
        }
        assert_eq!(Downlink::parse(&body), Err(err));
    }
}
