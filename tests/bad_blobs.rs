//! A bad blob is a clear error that names what is wrong, never a panic and never a model.

mod common;

use common::blobs::{
    edit_loads_consistently, int8_everywhere, load, reseal_checksum, small_pap_blob,
    small_pap_config,
};
use common::buffers;
use policy_core::blob::{write, TensorData, TensorId, BASE_VERSION, ENTRY_SIZE, TABLE_OFFSET};
use policy_core::{
    AlignedBuf, BlobError, Config, Episode, Features, Model, Odometry, PolarGoal, Projector,
};
use proptest::prelude::*;
use test_support::random_frame;

fn entry(i: usize) -> usize {
    TABLE_OFFSET + 4 + ENTRY_SIZE * i
}

#[test]
fn the_valid_blob_loads() {
    assert_eq!(load(&small_pap_blob()), Ok(()));
}

#[test]
fn truncated_at_every_length_is_an_error() {
    let b = small_pap_blob();
    for len in 0..b.len() {
        match load(&b[..len]) {
            Err(BlobError::TooShort { .. }) | Err(BlobError::SizeMismatch { .. }) => {}
            other => panic!("truncated to {len} of {} bytes: {other:?}", b.len()),
        }
    }
}

#[test]
fn every_flipped_byte_is_caught() {
    let b = small_pap_blob();
    for i in 0..b.len() {
        let mut c = b.clone();
        c[i] ^= 0x5A;
        assert!(load(&c).is_err(), "flip at byte {i} went unnoticed");
    }
}

#[test]
fn wrong_magic_and_version() {
    let mut b = small_pap_blob();
    b[0] = b'X';
    assert_eq!(load(&b), Err(BlobError::BadMagic));
    let mut b = small_pap_blob();
    b[8..10].copy_from_slice(&7u16.to_le_bytes());
    reseal_checksum(&mut b);
    assert_eq!(load(&b), Err(BlobError::UnsupportedVersion(7)));
    let err = BlobError::UnsupportedVersion(7).to_string();
    assert!(err.contains("policy-tools quantize"), "{err}");
}

/// A version-1 blob (every tensor at its default dtype, the layout unchanged) still loads,
/// and steps exactly as the same bytes marked version 2; version 1 knows no int8 or f32
/// matrices.
#[test]
fn version_1_blobs_load_and_refuse_the_new_dtypes() {
    let v2 = small_pap_blob();
    assert_eq!(v2[8..10], BASE_VERSION.to_le_bytes());
    let mut v1 = v2.clone();
    v1[8..10].copy_from_slice(&1u16.to_le_bytes());
    reseal_checksum(&mut v1);
    let (a, b) = (AlignedBuf::from_bytes(&v1), AlignedBuf::from_bytes(&v2));
    let (m1, m2) = (
        Model::from_bytes(a.as_bytes()).unwrap(),
        Model::from_bytes(b.as_bytes()).unwrap(),
    );
    assert_eq!((m1.format_version(), m2.format_version()), (1, 2));
    let frame = random_frame(&small_pap_config(), 4);
    assert_eq!(step_once(&m1, &frame), step_once(&m2, &frame));

    let plan = int8_everywhere(&small_pap_config(), 7);
    let mut bytes = write(&small_pap_config(), &plan).unwrap();
    bytes[8..10].copy_from_slice(&1u16.to_le_bytes());
    reseal_checksum(&mut bytes);
    let err = load(&bytes).unwrap_err();
    assert!(
        matches!(err, BlobError::WrongDtype { found: 3, .. }),
        "{err}"
    );
}

/// The same weights as int8 and as f32 holding the int8 values times their scales exactly:
/// a step of each agrees within f32 rounding, for every projector kind (so every matrix view
/// reads int8 rows as the spec says: values first, then the row scales).
#[test]
fn int8_matrices_step_as_their_dequantised_f32() {
    use policy_core::AttentionScore::Cosine;
    for projector in [
        Projector::CrossAttention {
            queries: 2,
            heads: 2,
        },
        Projector::PureAttention {
            queries: 2,
            score: Cosine,
        },
        Projector::LinearPatchwise { dim: 3 },
        Projector::Pca { components: 2 },
        Projector::SelfAttention {
            qk_dim: 4,
            value_dim: 2,
        },
    ] {
        let config = Config {
            projector,
            ..small_pap_config()
        };
        let int8 = int8_everywhere(&config, 11);
        let wide: Vec<(TensorId, TensorData)> = int8
            .iter()
            .map(|(id, d)| match d {
                TensorData::I8 {
                    rows,
                    cols,
                    values,
                    scales,
                } => (
                    *id,
                    TensorData::F32 {
                        rows: *rows,
                        cols: *cols,
                        values: values
                            .iter()
                            .enumerate()
                            .map(|(i, q)| scales[i / cols] * *q as f32)
                            .collect(),
                    },
                ),
                other => (*id, other.clone()),
            })
            .collect();
        let (a, b) = (
            AlignedBuf::from_bytes(&write(&config, &int8).unwrap()),
            AlignedBuf::from_bytes(&write(&config, &wide).unwrap()),
        );
        let (mq, mw) = (
            Model::from_bytes(a.as_bytes()).unwrap(),
            Model::from_bytes(b.as_bytes()).unwrap(),
        );
        assert!(a.as_bytes().len() < b.as_bytes().len());
        let frame = random_frame(&config, 5);
        let (lq, lw) = (step_once(&mq, &frame), step_once(&mw, &frame));
        for (i, (x, y)) in lq.iter().zip(&lw).enumerate() {
            let tol = 1e-4 * (1.0 + y.abs());
            assert!(
                (x - y).abs() <= tol,
                "{projector:?} logit {i}: int8 {x} f32 {y}"
            );
        }
    }
}

/// The non-finite scale of an int8 row is refused, naming the tensor and the row.
#[test]
fn int8_scales_must_be_finite() {
    let config = small_pap_config();
    let mut tensors = int8_everywhere(&config, 3);
    for (id, d) in &mut tensors {
        if let (TensorId::OUT_WEIGHT, TensorData::I8 { scales, .. }) = (*id, d) {
            scales[4] = f32::INFINITY;
        }
    }
    let bytes = write(&config, &tensors).unwrap();
    let err = load(&bytes).unwrap_err();
    assert_eq!(
        err,
        BlobError::NonFiniteScale {
            tensor: TensorId::OUT_WEIGHT,
            row: 4
        }
    );
    assert!(err.to_string().contains("proj.out_weight"), "{err}");
}

/// int8 codes are -127..=127 (weights/README.md): the writer refuses -128 and the reader
/// refuses a blob holding it, naming the tensor and the value's index; the extremes +-127
/// load.
#[test]
fn int8_code_minus_128_is_refused_by_the_writer_and_the_reader() {
    let config = small_pap_config();
    let mut tensors = int8_everywhere(&config, 5);
    for (id, d) in &mut tensors {
        if let TensorData::I8 { values, .. } = d {
            values[0] = -127;
            values[1] = 127;
            if *id == TensorId::OUT_WEIGHT {
                values[3] = i8::MIN;
            }
        }
    }
    assert_eq!(
        write(&config, &tensors).unwrap_err(),
        BlobError::Int8OutOfRange {
            tensor: TensorId::OUT_WEIGHT,
            index: 3
        }
    );
    for (id, d) in &mut tensors {
        if let (TensorId::OUT_WEIGHT, TensorData::I8 { values, .. }) = (*id, d) {
            values[3] = -127;
        }
    }
    let mut bytes = write(&config, &tensors).unwrap();
    assert_eq!(load(&bytes), Ok(()), "-127 and 127 are codes");
    // The same bytes with one value turned into -128 (0x80), re-sealed.
    let aligned = AlignedBuf::from_bytes(&bytes);
    let model = Model::from_bytes(aligned.as_bytes()).unwrap();
    let slot = model
        .tensor_table()
        .as_slice()
        .iter()
        .position(|s| s.id == TensorId::OUT_WEIGHT)
        .unwrap();
    let at = entry(slot) + 12;
    let offset = u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
    assert_eq!(bytes[offset + 3] as i8, -127);
    bytes[offset + 3] = 0x80;
    reseal_checksum(&mut bytes);
    let err = load(&bytes).unwrap_err();
    assert_eq!(
        err,
        BlobError::Int8OutOfRange {
            tensor: TensorId::OUT_WEIGHT,
            index: 3
        }
    );
    assert!(err.to_string().contains("proj.out_weight"), "{err}");
    assert!(err.to_string().contains("-127..=127"), "{err}");
}

/// The logits of one step from the start of an episode.
fn step_once(model: &Model<'_>, frame: &[f32]) -> Vec<f32> {
    let (mut scratch, mut hidden) = buffers(model);
    let mut episode = Episode::new(model.config(), &mut hidden).unwrap();
    episode.start(PolarGoal { r: 5.0, phi: 0.3 }).unwrap();
    let odom = Odometry {
        x: 0.1,
        v: 0.2,
        ..Odometry::default()
    };
    let out = model
        .step(&mut scratch, &mut episode, Features::F32(frame), &odom)
        .unwrap();
    out.logits().to_vec()
}

#[test]
fn checksum_mismatch_reports_both_values() {
    let mut b = small_pap_blob();
    let last = b.len() - 1;
    b[last] ^= 1;
    let err = load(&b).unwrap_err();
    assert!(matches!(err, BlobError::ChecksumMismatch { .. }));
    assert!(err.to_string().contains("checksum"), "{err}");
}

#[test]
fn wrong_shape_names_the_tensor() {
    let mut b = small_pap_blob();
    // The first table entry is the PAP score vectors (K x E): claim one more row.
    let at = entry(0);
    let rows = u32::from_le_bytes(b[at + 4..at + 8].try_into().unwrap());
    b[at + 4..at + 8].copy_from_slice(&(rows + 1).to_le_bytes());
    reseal_checksum(&mut b);
    let err = load(&b).unwrap_err();
    assert_eq!(
        err,
        BlobError::WrongShape {
            tensor: TensorId::SCORE_VECTORS,
            expected: (2, 8),
            found: (3, 8)
        }
    );
    assert!(err.to_string().contains("proj.score_vectors"), "{err}");
}

#[test]
fn wrong_dtype_missing_unknown_and_misaligned_tensors() {
    // A table entry's dtype byte: (entry, dtype, what), refused as a wrong dtype or, where
    // the dtype is allowed, a wrong length, naming the tensor.
    let out_weight = TensorId::OUT_WEIGHT;
    for (i, dtype, what, named, as_length) in [
        (
            1,
            9,
            "out_weight claims a dtype that does not exist",
            out_weight,
            false,
        ),
        (
            0,
            1,
            "the score vectors claim f16 (f32 in every plan)",
            TensorId::SCORE_VECTORS,
            false,
        ),
        (
            1,
            2,
            "out_weight claims f32 (allowed) with the length of f16",
            out_weight,
            true,
        ),
    ] {
        let mut b = small_pap_blob();
        b[entry(i) + 2] = dtype;
        reseal_checksum(&mut b);
        match load(&b) {
            Err(BlobError::WrongDtype { tensor, .. }) if !as_length => {
                assert_eq!(tensor, named, "{what}")
            }
            Err(BlobError::WrongLength { tensor, .. }) if as_length => {
                assert_eq!(tensor, named, "{what}")
            }
            other => panic!("{what}: {other:?}"),
        }
    }

    let mut b = small_pap_blob();
    b[entry(0)..entry(0) + 2].copy_from_slice(&0x0777u16.to_le_bytes());
    reseal_checksum(&mut b);
    assert_eq!(load(&b), Err(BlobError::UnknownTensor { id: 0x0777 }));

    let mut b = small_pap_blob();
    let first = b[entry(0)..entry(1)].to_vec();
    b[entry(1)..entry(2)].copy_from_slice(&first);
    reseal_checksum(&mut b);
    assert_eq!(
        load(&b),
        Err(BlobError::DuplicateTensor(TensorId::SCORE_VECTORS))
    );

    let mut b = small_pap_blob();
    let at = entry(2) + 12;
    let off = u32::from_le_bytes(b[at..at + 4].try_into().unwrap());
    b[at..at + 4].copy_from_slice(&(off + 2).to_le_bytes());
    reseal_checksum(&mut b);
    assert!(matches!(load(&b), Err(BlobError::MisalignedTensor { .. })));

    let mut b = small_pap_blob();
    let at = entry(3) + 12;
    b[at..at + 4].copy_from_slice(&(u32::MAX - 63).to_le_bytes());
    reseal_checksum(&mut b);
    assert!(matches!(load(&b), Err(BlobError::OutOfBounds { .. })));
}

#[test]
fn nan_weight_is_rejected() {
    let mut b = small_pap_blob();
    let at = entry(0) + 12;
    let off = u32::from_le_bytes(b[at..at + 4].try_into().unwrap()) as usize;
    b[off..off + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    reseal_checksum(&mut b);
    assert_eq!(
        load(&b),
        Err(BlobError::NonFinite {
            tensor: TensorId::SCORE_VECTORS,
            index: 0
        })
    );
}

#[test]
fn misaligned_base_is_rejected() {
    let b = small_pap_blob();
    let mut shifted = vec![0u8; b.len() + 1];
    shifted[1..].copy_from_slice(&b);
    let aligned = AlignedBuf::from_bytes(&shifted);
    assert_eq!(
        Model::from_bytes(&aligned.as_bytes()[1..]).map(|_| ()),
        Err(BlobError::MisalignedBase)
    );
}

#[test]
fn config_errors_name_the_field() {
    let mut b = small_pap_blob();
    // tokens (first u32 of the config record) = 0
    b[24..28].copy_from_slice(&0u32.to_le_bytes());
    reseal_checksum(&mut b);
    let err = load(&b).unwrap_err();
    assert!(err.to_string().contains("tokens"), "{err}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    /// Arbitrary edits to the header and table, re-sealed so the checksum passes: never a
    /// panic, and whatever loads still has a consistent config.
    #[test]
    fn resealed_header_edits_never_panic(edits in prop::collection::vec((0usize..400, any::<u8>()), 1..6)) {
        edit_loads_consistently(small_pap_blob(), &edits, |_| {})?;
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        let aligned = AlignedBuf::from_bytes(&bytes);
        let _ = Model::from_bytes(aligned.as_bytes());
    }
}
