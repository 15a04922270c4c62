//! The Hello handshake: every Hello is checked for schema and model, also one of the session
//! already open, and a refused one closes the link.

mod common;

use common::*;
use firmware_bridge::host::LinkHost;
use firmware_bridge::link::{LinkError, Received, Receiver};
use firmware_bridge::supervisor::Faults;
use firmware_bridge::wire::{Downlink, FaultCode, Hello, Odometry, SCHEMA_VERSION};
use firmware_bridge::{Controller, Instant, SupervisorConfig, Workspace};
use policy_core::Model;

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

fn hello(host: &mut LinkHost, schema: u16, session: u32, model_checksum: u32) -> Vec<u8> {
    host.send(&Downlink::Hello(Hello {
        schema,
        session,
        model_checksum,
    }))
    .unwrap()
}

#[test]
fn a_hello_of_the_open_session_is_checked_and_a_bad_one_closes_the_link() {
    let mut rx = Receiver::new(1234);
    let mut host = LinkHost::new();
    let mut input = host.hello(5, 1234).unwrap();
    input.extend(host.heartbeat(1).unwrap());
    // The case: schema 99, the same session, the wrong model.
    input.extend(hello(&mut host, 99, 5, 4321));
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
    let mut input = host.hello(5, 1234).unwrap();
    input.extend(hello(&mut host, SCHEMA_VERSION, 5, 4321));
    input.extend(host.heartbeat(3).unwrap());
    let got = receive(&mut rx, &input);
    assert_eq!(
        got,
        [
            Ok(()),
            Err(LinkError::ModelMismatch {
                got: 4321,
                expected: 1234
            }),
            Err(LinkError::NotOpen),
        ]
    );
    // A good Hello (a repeated one of the same session is fine too) opens it again.
    let mut input = host.hello(5, 1234).unwrap();
    input.extend(host.hello(5, 1234).unwrap());
    input.extend(host.heartbeat(4).unwrap());
    assert_eq!(receive(&mut rx, &input), [Ok(()), Ok(()), Ok(())]);
    assert_eq!(rx.counters().refused_before_hello, 4);
}

#[test]
fn the_controller_raises_the_fault_of_a_bad_hello_in_the_open_session() {
    let blob = random_blob(&cap(), 8, 0.0);
    let model = Model::from_bytes(blob.as_bytes()).unwrap();
    let req = model.requirements();
    let mut scratch = vec![0.0; req.scratch_f32];
    let mut hidden = vec![0.0; req.hidden_f32];
    let mut ctl = Controller::new(&model, &mut hidden, SupervisorConfig::default()).unwrap();
    let mut host = LinkHost::new();
    let mut ws = Workspace::new(&mut scratch);
    let input = host.hello(5, model.checksum()).unwrap();
    let p = ctl.poll(&mut ws, &input, Instant::from_millis(0));
    assert_eq!(p.consumed, input.len());
    assert!(!p.faults.contains(Faults::LINK_CLOSED), "{:?}", p.faults);
    let mut input = hello(&mut host, 99, 5, model.checksum() ^ 1);
    input.extend(host.odometry(Odometry::default()).unwrap());
    let p = ctl.poll(&mut ws, &input, Instant::from_millis(10));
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
}
