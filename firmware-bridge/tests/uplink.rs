//! The controller's uplink: status, command and faults decode on the host.

mod common;

use common::*;
use firmware_bridge::control::UPLINK_FRAMED;
use firmware_bridge::encoder::parse_uplink;
use firmware_bridge::framing::{Accumulator, Fed};
use firmware_bridge::supervisor::Faults;
use firmware_bridge::wire::{FaultCode, Odometry, Uplink};
use firmware_bridge::{Controller, Instant, SupervisorConfig, Workspace};
use policy_core::Model;

#[test]
fn status_command_and_faults_reach_the_host() {
    let blob = random_blob(&cap(), 8, 0.0);
    let model = Model::from_bytes(bytes_of(&blob)).unwrap();
    let req = model.requirements();
    let mut scratch = vec![0.0; req.scratch_f32];
    let mut hidden = vec![0.0; req.hidden_f32];
    let mut ctl = Controller::new(&model, &mut hidden, SupervisorConfig::default()).unwrap();
    let mut host = Host::new();
    let mut input = host.hello(4, model.checksum() ^ 1);
    input.extend(host.hello(5, model.checksum()));
    input.extend(host.odom(Odometry::default()));
    let mut ws = Workspace::new(&mut scratch);
    let mut faults = Vec::new();
    let mut rest: &[u8] = &input;
    while !rest.is_empty() {
        let p = ctl.poll(&mut ws, rest, Instant::from_millis(0));
        faults.extend(p.fault);
        rest = &rest[p.consumed..];
    }
    assert!(matches!(faults[0], FaultCode::ModelMismatch { .. }));
    // Odometry goes stale 200 ms later: reported once.
    let p = ctl.poll(&mut ws, &[], Instant::from_millis(300));
    assert_eq!(
        p.fault,
        Some(FaultCode::SourceStale {
            source: Faults::ODOMETRY_STALE
        })
    );
    assert_eq!(
        ctl.poll(&mut ws, &[], Instant::from_millis(310)).fault,
        None
    );

    let mut out = [0u8; UPLINK_FRAMED];
    let mut acc = Accumulator::<UPLINK_FRAMED>::new();
    let status = Uplink::Status(ctl.status());
    let command = Uplink::Command(ctl.command());
    for (seq, msg) in [status, command, Uplink::Fault(faults[0])]
        .iter()
        .enumerate()
    {
        let n = ctl.encode_uplink(msg, &mut out).unwrap();
        assert_eq!(acc.feed(&out[..n]), (n, Fed::Frame));
        assert_eq!(
            parse_uplink(acc.frame().unwrap()).unwrap(),
            (seq as u32, *msg)
        );
    }
    let Uplink::Status(s) = status else { panic!() };
    assert_eq!(s.counters.refused_before_hello, 1);
    assert_eq!(s.counters.packets_ok, 2);
}

/// What firmware sends for a blob it refused at boot: the `BlobError`'s code and detail,
/// framed and parsed back, naming the variant.
#[test]
fn a_refused_blob_reaches_the_host_as_model_invalid() {
    use firmware_bridge::encoder::Encoder;
    use firmware_bridge::wire::{blob_error_code, blob_error_name};

    let mut bytes = bytes_of(&random_blob(&cap(), 8, 0.0)).to_vec();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    let words = bytes_to_words(&bytes);
    let err = match Model::from_bytes(&bytemuck::cast_slice::<u32, u8>(&words)[..bytes.len()]) {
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
    let mut acc = Accumulator::<UPLINK_FRAMED>::new();
    assert_eq!(acc.feed(&out[..n]), (n, Fed::Frame));
    assert_eq!(parse_uplink(acc.frame().unwrap()).unwrap(), (0, msg));
}

fn bytes_to_words(b: &[u8]) -> Vec<u32> {
    let mut w = vec![0u32; b.len().div_ceil(4)];
    bytemuck::cast_slice_mut::<u32, u8>(&mut w)[..b.len()].copy_from_slice(b);
    w
}
