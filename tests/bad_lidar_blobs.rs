//! The lidar encoder's part of the config record (weights/README.md, section 5): every field
//! checked, each refusal naming the layer and field, and no edit a panic.

mod common;

use common::blobs::{edit_loads_consistently, load_config, reseal_checksum, small_config};
use common::buffers;
use policy_core::{
    AlignedBuf, BlobError, Config, ConfigError, Conv1d, ConvStack, Episode, Features, Model,
    Odometry, PolarGoal, Projector, StepError,
};
use proptest::prelude::*;
use test_support::{random_blob, random_frame, Init};

/// Byte offsets in the blob of the record's fields the lidar kind uses.
const RECORD: usize = 20;
const EMBED_DIM: usize = RECORD + 8;
const LAYERS: usize = RECORD + 12;
const KERNELS: usize = RECORD + 16;
const STRIDES: usize = RECORD + 20;
const CHANNELS: usize = RECORD + 56;

fn convs() -> ConvStack {
    let layer = |channels, kernel, stride| Conv1d {
        channels,
        kernel,
        stride,
    };
    ConvStack::new(&[layer(4, 5, 2), layer(6, 3, 2)]).unwrap()
}

/// [`small_config`] over a scan of 24 beams.
fn config() -> Config {
    Config {
        tokens: 24,
        embed_dim: 1,
        ..small_config(Projector::Lidar { convs: convs() })
    }
}

fn blob() -> Vec<u8> {
    random_blob(&config(), 5, &Init::FAN_IN)
}

/// The blob with `bytes` written at `at`, re-sealed.
fn edited(at: usize, bytes: &[u8]) -> Result<Config, BlobError> {
    let mut b = blob();
    b[at..at + bytes.len()].copy_from_slice(bytes);
    reseal_checksum(&mut b);
    load_config(&b)
}

fn conv_error(err: Result<Config, BlobError>) -> (usize, &'static str, usize) {
    match err {
        Err(BlobError::Config(ConfigError::BadConvLayer {
            layer,
            field,
            value,
            ..
        })) => (layer, field, value),
        other => panic!("expected a conv layer error, got {other:?}"),
    }
}

#[test]
fn the_record_round_trips_and_the_model_steps_a_whole_scan() {
    let b = blob();
    assert_eq!(&b[KERNELS..KERNELS + 4], &[5, 3, 0, 0]);
    assert_eq!(&b[STRIDES..STRIDES + 4], &[2, 2, 0, 0]);
    assert_eq!(&b[CHANNELS..CHANNELS + 8], &[4, 0, 6, 0, 0, 0, 0, 0]);
    assert_eq!(load_config(&b), Ok(config()));
    let aligned = AlignedBuf::from_bytes(&b);
    let model = Model::from_bytes(aligned.as_bytes()).unwrap();
    // 24 beams -> 12 -> 6 positions of 6 channels.
    assert_eq!(model.config().bottleneck(), 36);
    let req = model.requirements();
    let mut scratch = vec![0f32; req.scratch_f32];
    assert_eq!(
        model.begin_frame(&mut scratch).err(),
        Some(StepError::NeedsWholeFrame)
    );
    let mut hidden = vec![0f32; req.hidden_f32];
    let mut episode = Episode::new(model.config(), &mut hidden).unwrap();
    episode.start(PolarGoal { r: 4.0, phi: 0.5 }).unwrap();
    let scan = random_frame(model.config(), 9);
    let odom = Odometry::default();
    let out = model.step(&mut scratch, &mut episode, Features::F32(&scan), &odom);
    assert!(out.unwrap().logits().iter().all(|x| x.is_finite()));
}

#[test]
fn layer_count_outside_one_to_four() {
    for n in [0u32, 5, 255] {
        match edited(LAYERS, &n.to_le_bytes()) {
            Err(BlobError::Config(ConfigError::OutOfRange { field, value, .. })) => {
                assert_eq!((field, value), ("conv layers", n as usize));
            }
            other => panic!("{n} layers: {other:?}"),
        }
    }
}

#[test]
fn each_layer_field_is_checked() {
    let cases: [(usize, u8, (usize, &str, usize)); 8] = [
        (KERNELS, 4, (0, "kernel", 4)),
        (KERNELS + 1, 0, (1, "kernel", 0)),
        (KERNELS + 1, 65, (1, "kernel", 65)),
        // 12 inputs to layer 1: a kernel of 27 pads by 13, more than the scan wraps.
        (KERNELS + 1, 27, (1, "kernel", 27)),
        (STRIDES, 0, (0, "stride", 0)),
        (STRIDES + 1, 17, (1, "stride", 17)),
        (CHANNELS, 0, (0, "channels", 0)),
        (CHANNELS + 3, 1, (1, "channels", 256 + 6)),
    ];
    for (at, v, expected) in cases {
        assert_eq!(conv_error(edited(at, &[v])), expected, "byte {at} = {v}");
    }
}

#[test]
fn unused_layers_must_be_zero() {
    assert_eq!(conv_error(edited(KERNELS + 2, &[3])), (2, "kernel", 3));
    assert_eq!(conv_error(edited(STRIDES + 3, &[1])), (3, "stride", 1));
    assert_eq!(conv_error(edited(CHANNELS + 6, &[9])), (3, "channels", 9));
}

#[test]
fn a_scan_has_one_value_per_beam() {
    match edited(EMBED_DIM, &2u32.to_le_bytes()) {
        Err(BlobError::Config(ConfigError::OutOfRange { field, value, max })) => {
            assert_eq!((field, value, max), ("embed_dim", 2, 1));
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn messages_name_the_layer_and_field() {
    let err = edited(KERNELS + 1, &[4]).unwrap_err().to_string();
    assert!(
        err.contains("lidar conv layer 1") && err.contains("kernel"),
        "{err}"
    );
}

#[test]
fn other_kinds_still_refuse_the_reserved_bytes() {
    let c = Config {
        tokens: 4,
        embed_dim: 8,
        visual_dim: 6,
        hidden_size: 5,
        ..Config::paper(Projector::LinearPatchwise { dim: 2 })
    };
    let mut b = random_blob(&c, 1, &Init::FAN_IN);
    b[CHANNELS] = 1;
    reseal_checksum(&mut b);
    assert_eq!(
        load_config(&b),
        Err(BlobError::NonZeroReserved { offset: CHANNELS })
    );
}

#[test]
fn every_flipped_byte_is_caught() {
    let b = blob();
    for i in 0..b.len() {
        let mut c = b.clone();
        c[i] ^= 0x5A;
        assert!(load_config(&c).is_err(), "flip at byte {i} went unnoticed");
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    /// Resealed edits of the record and the table: never a panic, never an inconsistent model,
    /// and a model that loads steps a scan without panicking.
    #[test]
    fn resealed_record_edits_never_panic(edits in prop::collection::vec((0usize..200, any::<u8>()), 1..5)) {
        edit_loads_consistently(blob(), &edits, |model| {
            let (mut scratch, mut hidden) = buffers(model);
            let mut episode = Episode::new(model.config(), &mut hidden).unwrap();
            episode.start(PolarGoal { r: 3.0, phi: 0.0 }).unwrap();
            let scan = random_frame(model.config(), 2);
            let _ = model.step(&mut scratch, &mut episode, Features::F32(&scan), &Odometry::default());
        })?;
    }
}
