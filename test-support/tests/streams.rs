//! The streams are pinned: the tests' expected values and proptest regressions were recorded
//! against these exact bytes (CRC-32 of each, taken from the generators as they were before
//! they moved here), so a change to how anything is drawn fails here first.

use policy_core::checksum::crc32;
use policy_core::{AttentionScore, Config, Projector};
use test_support::{random_blob, random_frame, small_agent, Init, Rng, PAPER_ACTIONS, STOP_ACTION};

/// The firmware-bridge tests' model (their `common::cap()`) and their draw.
fn bridge_cap() -> Config {
    small_agent(
        Projector::CrossAttention {
            queries: 2,
            heads: 2,
        },
        16,
        32,
    )
}

/// The blob as format version 1 wrote it (the CRCs below were recorded then): the version
/// field back to 1 and the header checksum resealed; every other byte is the writer's.
fn as_version_1(mut blob: Vec<u8>) -> Vec<u8> {
    assert_eq!(blob[8..10], policy_core::blob::BASE_VERSION.to_le_bytes());
    blob[8..10].copy_from_slice(&1u16.to_le_bytes());
    let crc = crc32(&blob[policy_core::blob::CHECKSUM_START..]);
    blob[16..20].copy_from_slice(&crc.to_le_bytes());
    blob
}

fn bridge_init(stop_bias: f32) -> Init {
    Init {
        f16_gain: 2.0,
        f32_bound: Some(0.5),
        stop_bias,
    }
}

#[test]
fn bridge_blobs_are_unchanged() {
    for (seed, bias, crc) in [
        (3, 0.0, 0x28a2_64fb),
        (8, 0.0, 0xd7dc_e9bd),
        (11, -4.0, 0x7511_bab8),
        (5, 50.0, 0x475e_d88d),
        (21, -3.0, 0xde50_e14f),
    ] {
        let blob = as_version_1(random_blob(&bridge_cap(), seed, &bridge_init(bias)));
        assert_eq!(blob.len(), 41_408, "seed {seed}");
        assert_eq!(crc32(&blob), crc, "seed {seed}, stop bias {bias}");
    }
}

#[test]
fn fan_in_blob_and_frame_of_a_paper_config_are_unchanged() {
    let c = Config::paper(Projector::PureAttention {
        queries: 1,
        score: AttentionScore::Dot,
    });
    let blob = as_version_1(random_blob(&c, 7, &Init::FAN_IN));
    assert_eq!(blob.len(), 26_797_440);
    assert_eq!(crc32(&blob), 0xbf21_391e);
    let frame: Vec<u8> = random_frame(&c, 11)
        .iter()
        .flat_map(|x| x.to_le_bytes())
        .collect();
    assert_eq!(crc32(&frame), 0x57d7_606f);
}

#[test]
fn uniform_stream_is_unchanged() {
    let mut rng = Rng::new(4);
    let bytes: Vec<u8> = (0..1000)
        .flat_map(|_| rng.uniform().to_le_bytes())
        .collect();
    assert_eq!(crc32(&bytes), 0xa0db_0d0a);
}

#[test]
fn stop_action_is_the_zero_action() {
    assert_eq!(PAPER_ACTIONS[STOP_ACTION], [0.0, 0.0]);
    assert_eq!(
        PAPER_ACTIONS.iter().filter(|a| **a == [0.0, 0.0]).count(),
        1
    );
}
