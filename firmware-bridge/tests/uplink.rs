//! The controller's uplink: status, command and faults decode on the host, and a policy-core
//! refusal reaches it with its kind.

mod common;

use common::*;
use firmware_bridge::control::UPLINK_FRAMED;
use firmware_bridge::host::{LinkHost, UplinkReader};
use firmware_bridge::supervisor::Faults;
use firmware_bridge::wire::{
    Downlink, DropReason, FaultCode, FeatureChunk, FrameDrop, Odometry, StepErrorKind, Uplink,
};
use firmware_bridge::{Instant, Workspace};
use half::f16;
use policy_core::Model;

#[test]
fn status_command_and_faults_reach_the_host() {
    with_controller(&cap(), 8, 0.0, |ctl, scratch, id| {
        let mut host = LinkHost::new();
        let mut input = host.hello(4, other(id)).unwrap();
        input.extend(host.hello(5, id).unwrap());
        input.extend(host.odometry(Odometry::default()).unwrap());
        let mut ws = Workspace::new(scratch);
        let mut faults = Vec::new();
        let mut rest: &[u8] = &input;
        while !rest.is_empty() {
            let p = ctl.poll_and_decide(&mut ws, rest, Instant::from_millis(0));
            faults.extend(p.fault);
            rest = &rest[p.consumed..];
        }
        assert!(matches!(faults[0], FaultCode::ModelMismatch { .. }));
        // Odometry goes stale 200 ms later: reported once.
        let p = ctl.poll_and_decide(&mut ws, &[], Instant::from_millis(300));
        assert_eq!(
            p.fault,
            Some(FaultCode::SourceStale {
                source: Faults::ODOMETRY_STALE
            })
        );
        assert_eq!(
            ctl.poll_and_decide(&mut ws, &[], Instant::from_millis(310))
                .fault,
            None
        );
        // The queue kept what `Poll::fault` could not: the sources never heard from went stale in
        // the first poll too, behind the model mismatch.
        assert_eq!(ctl.take_fault(), Some(faults[0]));
        assert_eq!(
            ctl.take_fault(),
            Some(FaultCode::SourceStale {
                source: Faults::FRAME_STALE | Faults::HEARTBEAT_STALE | Faults::LIDAR_STALE
            })
        );
        assert_eq!(
            ctl.take_fault(),
            Some(FaultCode::SourceStale {
                source: Faults::ODOMETRY_STALE
            })
        );
        assert_eq!(ctl.take_fault(), None);
        assert_eq!(ctl.faults_lost(), 0);

        let mut out = [0u8; UPLINK_FRAMED];
        let mut reader = UplinkReader::new();
        let status = Uplink::Status(ctl.status());
        let command = Uplink::Command(ctl.command());
        for (seq, msg) in [status, command, Uplink::Fault(faults[0])]
            .iter()
            .enumerate()
        {
            let n = ctl.encode_uplink(msg, &mut out).unwrap();
            // Split mid-packet: nothing until the delimiter arrives.
            assert_eq!(reader.read(&out[..n / 2]), []);
            assert_eq!(reader.read(&out[n / 2..n]), [Ok((seq as u32, *msg))]);
        }
        let Uplink::Status(s) = status else { panic!() };
        assert_eq!(s.counters.refused_before_hello, 1);
        assert_eq!(s.counters.packets_ok, 2);
    })
}

/// The fault a frame's chunk raises when it arrives in an open, running session.
fn fault_of_chunk(data: &[u8]) -> Option<FaultCode> {
    with_controller(&cap(), 8, 0.0, |ctl, scratch, id| {
        let mut host = LinkHost::new();
        let mut input = host.hello(1, id).unwrap();
        input.extend(host.goal(1, 3.0, 0.0).unwrap());
        input.extend(host.odometry(Odometry::default()).unwrap());
        let chunk = FeatureChunk {
            frame: 42,
            index: 0,
            count: 2,
            data,
        };
        input.extend(host.send(&Downlink::FeatureChunk(chunk)).unwrap());
        let mut ws = Workspace::new(scratch);
        let mut fault = None;
        let mut rest: &[u8] = &input;
        while !rest.is_empty() && !ws.is_spent() {
            let p = ctl.poll_and_decide(&mut ws, rest, Instant::from_millis(0));
            // Only frame faults: the sources never fed go stale meanwhile.
            fault = fault.or(p
                .fault
                .filter(|f| matches!(f, FaultCode::FrameDropped { .. })));
            rest = &rest[p.consumed..];
        }
        // The fault as the host reads it back.
        let mut out = [0u8; UPLINK_FRAMED];
        let n = ctl.encode_uplink(&Uplink::Fault(fault?), &mut out).unwrap();
        match UplinkReader::new().read(&out[..n]).as_slice() {
            [Ok((_, Uplink::Fault(f)))] => Some(*f),
            other => panic!("uplink read {other:?}"),
        }
    })
}

#[test]
fn the_host_tells_a_nan_chunk_from_a_ragged_one() {
    let e = cap().embed_dim;
    let tokens: Vec<u8> = (0..2 * e)
        .flat_map(|i| f16::from_f32(i as f32 * 0.01).to_le_bytes())
        .collect();
    let mut nan = tokens.clone();
    nan[2 * e + 1] = 0x7E;
    let ragged = &tokens[..2 * (e + 3)];
    let nan_fault = fault_of_chunk(&nan).unwrap();
    assert_eq!(
        nan_fault,
        FaultCode::frame_refused(42, StepErrorKind::NonFiniteFeature)
    );
    assert_eq!(
        nan_fault.dropped(),
        Some(Ok(FrameDrop {
            frame: 42,
            reason: DropReason::Refused,
            refusal: Some(StepErrorKind::NonFiniteFeature)
        }))
    );
    assert_eq!(
        fault_of_chunk(ragged).unwrap().dropped(),
        Some(Ok(FrameDrop {
            frame: 42,
            reason: DropReason::Refused,
            refusal: Some(StepErrorKind::RaggedTokens)
        }))
    );
    // Whole finite tokens: no fault.
    assert_eq!(fault_of_chunk(&tokens), None);
}

/// What firmware sends for a blob it refused at boot: the `BlobError`'s code and detail,
/// framed and read back by the host, naming the variant.
#[test]
fn a_refused_blob_reaches_the_host_as_model_invalid() {
    use firmware_bridge::encoder::Encoder;
    use firmware_bridge::wire::{blob_error_code, blob_error_name};

    let mut bytes = random_blob(&cap(), 8, 0.0).as_bytes().to_vec();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    let aligned = policy_core::AlignedBuf::from_bytes(&bytes);
    let err = match Model::from_bytes(aligned.as_bytes()) {
        Ok(_) => panic!("a flipped bit passed validation"),
        Err(e) => e,
    };
    let (code, detail) = blob_error_code(&err);
    assert_eq!(blob_error_name(code), "ChecksumMismatch");
    let policy_core::BlobError::ChecksumMismatch { computed, .. } = err else {
        panic!("{err}")
    };
    assert_eq!(detail, computed);
    let msg = Uplink::Fault(FaultCode::ModelInvalid { code, detail });
    let mut enc: Encoder<{ firmware_bridge::control::UPLINK_PACKET }> = Encoder::new();
    let mut out = [0u8; UPLINK_FRAMED];
    let n = enc.encode(&msg, &mut out).unwrap();
    match UplinkReader::new().read(&out[..n]).as_slice() {
        [Ok((0, got))] => assert_eq!(*got, msg),
        other => panic!("uplink read {other:?}"),
    }
}
