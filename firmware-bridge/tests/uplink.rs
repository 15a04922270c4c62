//! The controller's uplink: status, command and faults decode on the host.

mod common;

use common::*;
use firmware_bridge::control::UPLINK_FRAMED;
use firmware_bridge::host::{LinkHost, UplinkReader};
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
    let mut host = LinkHost::new();
    let mut input = host.hello(4, model.checksum() ^ 1).unwrap();
    input.extend(host.hello(5, model.checksum()).unwrap());
    input.extend(host.odometry(Odometry::default()).unwrap());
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
}
