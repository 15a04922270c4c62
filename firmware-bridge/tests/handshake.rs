//! The Hello handshake: every Hello is checked for schema and model, also one of the session
//! already open, and a refused one closes the link.

mod common;

use common::*;
use firmware_bridge::host::LinkHost;
use firmware_bridge::link::{LinkError, Received, Receiver};
use firmware_bridge::supervisor::Faults;
use firmware_bridge::wire::{Downlink, FaultCode, Hello, Odometry, SCHEMA_VERSION};
use firmware_bridge::{Instant, Workspace};
use policy_core::blob::{encode_config, CHECKSUM_START, CONFIG_OFFSET, CONFIG_SIZE, TABLE_OFFSET};
use policy_core::checksum::crc32;
use policy_core::{AlignedBuf, Model};

/// Feeds `input` whole to `rx`, returning every outcome (messages as `Ok(())`).
fn receive(rx: &mut Receiver, input: &[u8]) -> Vec<Result<(), LinkError>> {
    let mut out = Vec::new();
    let mut rest = input;
    while !rest.is_empty() {
        let (n, r) = rx.poll(rest);
        rest = &rest[n..];
        match r {
            Received::Nothing => {}
            Received::Message { .. } => out.push(Ok(())),
            Received::Refused(e) => out.push(Err(e)),
        }
    }
    out
}

fn hello(host: &mut LinkHost, schema: u16, session: u32, model_id: ModelId) -> Vec<u8> {
    host.send(&Downlink::Hello(Hello {
        schema,
        session,
        model_id,
    }))
    .unwrap()
}

#[test]
fn a_hello_of_the_open_session_is_checked_and_a_bad_one_closes_the_link() {
    let (ours, theirs) = (ModelId::of(b"ours"), ModelId::of(b"theirs"));
    let mut rx = Receiver::new(ours);
    let mut host = LinkHost::new();
    let mut input = host.hello(5, ours).unwrap();
    input.extend(host.heartbeat(1).unwrap());
    // The case: schema 99, the same session, the wrong model.
    input.extend(hello(&mut host, 99, 5, theirs));
    input.extend(host.heartbeat(2).unwrap());
    let got = receive(&mut rx, &input);
    assert_eq!(
        got,
        [
            Ok(()),
            Ok(()),
            Err(LinkError::SchemaMismatch {
                got: 99,
                expected: SCHEMA_VERSION
            }),
            Err(LinkError::NotOpen),
        ]
    );
    assert!(!rx.is_open());

    // The right schema but another model, again in the open session.
    let mut input = host.hello(5, ours).unwrap();
    input.extend(hello(&mut host, SCHEMA_VERSION, 5, theirs));
    input.extend(host.heartbeat(3).unwrap());
    let got = receive(&mut rx, &input);
    assert_eq!(
        got,
        [
            Ok(()),
            Err(LinkError::ModelMismatch {
                got: theirs,
                expected: ours
            }),
            Err(LinkError::NotOpen),
        ]
    );
    // A good Hello (a repeated one of the same session is fine too) opens it again.
    let mut input = host.hello(5, ours).unwrap();
    input.extend(host.hello(5, ours).unwrap());
    input.extend(host.heartbeat(4).unwrap());
    assert_eq!(receive(&mut rx, &input), [Ok(()), Ok(()), Ok(())]);
    assert_eq!(rx.counters().refused_before_hello, 4);
}

#[test]
fn the_controller_raises_the_fault_of_a_bad_hello_in_the_open_session() {
    with_controller(&cap(), 8, 0.0, |ctl, scratch, id| {
        let mut host = LinkHost::new();
        let mut ws = Workspace::new(scratch);
        let input = host.hello(5, id).unwrap();
        let p = ctl.poll_and_decide(&mut ws, &input, Instant::from_millis(0));
        assert_eq!(p.consumed, input.len());
        assert!(!p.faults.contains(Faults::LINK_CLOSED), "{:?}", p.faults);
        let mut input = hello(&mut host, 99, 5, other(id));
        input.extend(host.odometry(Odometry::default()).unwrap());
        let p = ctl.poll_and_decide(&mut ws, &input, Instant::from_millis(10));
        assert_eq!(
            p.fault,
            Some(FaultCode::SchemaMismatch {
                got: 99,
                expected: SCHEMA_VERSION
            })
        );
        assert!(p.faults.contains(Faults::LINK_CLOSED), "{:?}", p.faults);
        assert_eq!(
            ctl.counters().packets_ok,
            1,
            "the odometry after it was refused"
        );
    })
}

/// Overwrites `bytes[at..at + 4]` so that `crc32(bytes[from..])` is `target`. CRC-32 is
/// affine over GF(2) in the message bits, so the 32 unknown bits solve a 32 x 32 linear
/// system; returns false where the system has no solution.
fn forge_crc(bytes: &mut [u8], from: usize, at: usize, target: u32) -> bool {
    let mut crc_with = |x: u32| {
        bytes[at..at + 4].copy_from_slice(&x.to_le_bytes());
        crc32(&bytes[from..])
    };
    let base = crc_with(0);
    let columns: Vec<u32> = (0..32).map(|i| crc_with(1 << i) ^ base).collect();
    let want = target ^ base;
    // One row per CRC bit: which unknown bits flip it, and whether it must flip.
    let mut rows: Vec<(u32, u32)> = (0..32)
        .map(|r| {
            let m = (0..32).fold(0u32, |m, i| m | ((columns[i] >> r) & 1) << i);
            (m, (want >> r) & 1)
        })
        .collect();
    let mut pivots = Vec::new();
    for col in 0..32 {
        let row = pivots.len();
        let Some(p) = (row..32).find(|&r| rows[r].0 >> col & 1 == 1) else {
            continue;
        };
        rows.swap(row, p);
        let pivot = rows[row];
        for (r, other) in rows.iter_mut().enumerate() {
            if r != row && other.0 >> col & 1 == 1 {
                *other = (other.0 ^ pivot.0, other.1 ^ pivot.1);
            }
        }
        pivots.push(col);
    }
    let x = pivots
        .iter()
        .enumerate()
        .fold(0u32, |x, (row, &col)| x | rows[row].1 << col);
    crc_with(x) == target
}

/// The forgery: the reset radius set to 50 m, then four bytes after the tensor table
/// fixed so that the blob keeps its CRC-32. It loads, and only the SHA-256 tells it apart.
fn forged_blob(genuine: &[u8]) -> AlignedBuf {
    let model = Model::from_bytes(genuine).unwrap();
    let mut config = *model.config();
    config.reset_radius = 50.0;
    let mut bytes = genuine.to_vec();
    bytes[CONFIG_OFFSET..CONFIG_OFFSET + CONFIG_SIZE].copy_from_slice(&encode_config(&config));
    for at in TABLE_OFFSET..bytes.len() - 4 {
        let mut candidate = bytes.clone();
        if !forge_crc(&mut candidate, CHECKSUM_START, at, model.checksum()) {
            continue;
        }
        let aligned = AlignedBuf::from_bytes(&candidate);
        if Model::from_bytes(aligned.as_bytes()).is_ok() {
            return aligned;
        }
    }
    panic!("no four bytes to forge the CRC in");
}

#[test]
fn a_blob_forged_to_keep_its_crc_is_refused_by_the_handshake() {
    let genuine = random_blob(&cap(), 8, 0.0);
    let forged = forged_blob(genuine.as_bytes());
    let (genuine, forged) = (
        Model::from_bytes(genuine.as_bytes()).unwrap(),
        Model::from_bytes(forged.as_bytes()).unwrap(),
    );
    assert_eq!(forged.checksum(), genuine.checksum(), "the CRC cannot tell");
    assert_eq!(forged.config().reset_radius, 50.0);
    assert_ne!(ModelId::of_model(&forged), ModelId::of_model(&genuine));

    // Either way round: the controller runs one, the host announces the other.
    for (runs, announced) in [(&forged, &genuine), (&genuine, &forged)] {
        let (mut scratch, mut hidden) = buffers(runs);
        let mut ctl = controller(runs, &mut hidden);
        let mut host = LinkHost::new();
        let mut input = host.hello(1, ModelId::of_model(announced)).unwrap();
        input.extend(host.goal(1, 5.0, 0.0).unwrap());
        let mut ws = Workspace::new(&mut scratch);
        let p = ctl.poll_and_decide(&mut ws, &input, Instant::from_millis(0));
        assert_eq!(
            p.fault,
            Some(FaultCode::ModelMismatch {
                got: ModelId::of_model(announced),
                expected: ModelId::of_model(runs),
            })
        );
        assert!(p.faults.contains(Faults::LINK_CLOSED));
        assert_eq!(
            ctl.mode(),
            firmware_bridge::Mode::AwaitingGoal,
            "goal not acted on"
        );
        assert_eq!(ctl.counters().packets_ok, 0);
    }
}
