//! The lidar agent's `Scan` message: it survives the link for every beam count that fits,
//! arbitrary scan bodies never panic, oversized or ragged scans are refused by field, and the
//! controller steps a lidar blob on it (the same action as policy-core on `mm / 1000`), while
//! features for a lidar blob and a scan for a ViT blob are counted drops, not steps.

mod common;

use common::*;
use firmware_bridge::encoder::MAX_FRAMED;
use firmware_bridge::framing::{Accumulator, Fed};
use firmware_bridge::host::LinkHost;
use firmware_bridge::wire::{
    Downlink, DropReason, FaultCode, Odometry, Packet, Scan, WireError, MAX_FRAME, MAX_SCAN_BEAMS,
    MAX_SCAN_BYTES,
};
use firmware_bridge::{HostEncoder, Instant, Workspace};
use policy_core::{Config, Episode, Features, Model, PolarGoal};
use proptest::prelude::*;

fn mm_bytes(ranges_mm: &[u16]) -> Vec<u8> {
    ranges_mm.iter().flat_map(|r| r.to_le_bytes()).collect()
}

#[test]
fn oversized_ragged_and_empty_scans_are_refused() {
    let mut out = vec![0u8; MAX_FRAMED];
    let big = vec![0u8; MAX_SCAN_BYTES + 2];
    let scan = |ranges_mm| {
        Downlink::Scan(Scan {
            frame: 1,
            ranges_mm,
        })
    };
    assert_eq!(
        scan(&big).emit(&mut out),
        Err(WireError::PayloadTooLarge {
            field: "scan.ranges_mm",
            len: MAX_SCAN_BYTES + 2,
            max: MAX_SCAN_BYTES
        })
    );
    for bad in [&[][..], &[1, 2, 3][..]] {
        assert_eq!(
            scan(bad).emit(&mut out),
            Err(WireError::BadField {
                field: "scan.ranges_mm"
            })
        );
    }
    // The largest scan fits one packet of the link.
    let full = vec![0xFFu8; MAX_SCAN_BYTES];
    assert!(HostEncoder::new().encode(&scan(&full), &mut out).is_ok());
}

/// A session on `blob` (hello, goal, odometry, lidar zones clear, heartbeat) and then `tail`;
/// returns every poll's step and fault, and the controller's counters.
fn session(
    config: &Config,
    tail: impl FnOnce(&mut LinkHost) -> Vec<u8>,
) -> (Vec<policy_core::StepOutput>, Vec<FaultCode>, u32) {
    with_controller(config, 7, -4.0, |ctl, scratch, id| {
        let mut host = LinkHost::new();
        let mut wire = host.hello(1, id).unwrap();
        wire.extend(host.goal(1, 4.0, 0.3).unwrap());
        wire.extend(host.odometry(Odometry::default()).unwrap());
        wire.extend(host.lidar(clear_scan()).unwrap());
        wire.extend(host.heartbeat(0).unwrap());
        wire.extend(tail(&mut host));
        let (mut steps, mut faults) = (Vec::new(), Vec::new());
        let mut cursor = 0;
        for _ in 0..64 {
            let mut ws = Workspace::new(scratch);
            let p = ctl.poll_and_decide(&mut ws, &wire[cursor..], Instant::from_millis(10));
            cursor += p.consumed;
            steps.extend(p.stepped);
            while let Some(f) = ctl.take_fault() {
                faults.push(f);
            }
            if cursor == wire.len() {
                break;
            }
        }
        (steps, faults, ctl.counters().frames_dropped)
    })
}

fn dropped(faults: &[FaultCode]) -> Vec<DropReason> {
    faults
        .iter()
        .filter_map(|f| f.dropped().map(|d| d.unwrap().reason))
        .collect()
}

#[test]
fn features_for_a_lidar_blob_are_one_counted_drop_per_frame() {
    let config = lidar();
    let mut rng = common::Rng::new(3);
    let (steps, faults, drops) = session(&config, |host| {
        // A 36-token "ViT frame" of E = 1, in 4 chunks: the wrong observation.
        let features = random_features(&mut rng, &config);
        host.features(5, &features, 1, 9).unwrap()
    });
    assert!(steps.is_empty());
    assert_eq!(dropped(&faults), vec![DropReason::WrongInput]);
    assert_eq!(drops, 1);
}

#[test]
fn a_scan_for_a_vit_blob_is_a_counted_drop() {
    let (steps, faults, drops) = session(&cap(), |host| host.scan(5, &[1000; 16]).unwrap());
    assert!(steps.is_empty());
    assert_eq!(dropped(&faults), vec![DropReason::WrongInput]);
    assert_eq!(drops, 1);
}

#[test]
fn a_scan_of_the_wrong_beam_count_is_refused_not_a_panic() {
    for beams in [1usize, 35, 37, MAX_SCAN_BEAMS] {
        let ranges = vec![2000u16; beams];
        let (steps, faults, drops) = session(&lidar(), |host| host.scan(5, &ranges).unwrap());
        assert!(steps.is_empty(), "{beams} beams stepped");
        assert_eq!(dropped(&faults), vec![DropReason::Refused], "{beams} beams");
        assert_eq!(drops, 1);
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    #[test]
    fn scans_survive_the_link(
        ranges in proptest::collection::vec(any::<u16>(), 1..=MAX_SCAN_BEAMS),
        frame in any::<u32>(),
    ) {
        let data = mm_bytes(&ranges);
        let msg = Downlink::Scan(Scan { frame, ranges_mm: &data });
        let mut out = vec![0u8; MAX_FRAMED];
        let n = HostEncoder::new().encode(&msg, &mut out).unwrap();
        let mut acc = Accumulator::<MAX_FRAME>::new();
        prop_assert_eq!(acc.feed(&out[..n]), (n, Fed::Frame));
        let p = Packet::new_checked(acc.frame().unwrap()).unwrap();
        let parsed = Downlink::parse(p.message()).unwrap();
        prop_assert_eq!(parsed, msg);
        let Downlink::Scan(s) = parsed else { unreachable!() };
        prop_assert_eq!(s.beams(), ranges.len());
        for (m, mm) in s.ranges_m().zip(&ranges) {
            prop_assert_eq!(m, f32::from(*mm) / 1000.0);
        }
    }

    /// The Scan tag followed by anything: never a panic; what parses re-emits to itself.
    #[test]
    fn arbitrary_scan_bodies_parse_without_panic(
        body in proptest::collection::vec(any::<u8>(), 0..600),
    ) {
        let mut bytes = vec![7u8];
        bytes.extend(&body);
        downlink_reemits_itself(&bytes);
    }

    /// The controller's step on a scan is policy-core's step on the same ranges in metres.
    #[test]
    fn the_controller_steps_a_lidar_blob_on_the_scan(
        ranges in proptest::collection::vec(0u16..9000, 36),
    ) {
        let config = lidar();
        let (steps, faults, _) = session(&config, |host| host.scan(5, &ranges).unwrap());
        prop_assert!(dropped(&faults).is_empty(), "{:?}", faults);
        prop_assert_eq!(steps.len(), 1);
        let blob = random_blob(&config, 7, -4.0);
        let model = Model::from_bytes(blob.as_bytes()).unwrap();
        let (mut scratch, mut hidden) = buffers(&model);
        let mut episode = Episode::new(&config, &mut hidden).unwrap();
        episode.start(PolarGoal { r: 4.0, phi: 0.3 }).unwrap();
        let metres: Vec<f32> = ranges.iter().map(|&mm| f32::from(mm) / 1000.0).collect();
        let direct = model
            .step(&mut scratch, &mut episode, Features::F32(&metres), &policy_core::Odometry::default())
            .unwrap();
        prop_assert_eq!(steps[0], direct);
    }
}
