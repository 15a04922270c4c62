//! A bad blob is a clear error that names what is wrong, never a panic and never a model.

use policy_core::blob::{TensorId, CHECKSUM_START, ENTRY_SIZE, TABLE_OFFSET};
use policy_core::checksum::crc32;
use policy_core::{AlignedBuf, AttentionScore, BlobError, Config, Model, Projector};
use proptest::prelude::*;
use test_support::{random_blob, Init};

fn small_config() -> Config {
    Config {
        tokens: 6,
        embed_dim: 8,
        visual_dim: 12,
        odom_dim: 4,
        action_embed_dim: 3,
        goal_dim: 4,
        hidden_size: 5,
        ..Config::paper(Projector::PureAttention {
            queries: 2,
            score: AttentionScore::Dot,
        })
    }
}

fn blob() -> Vec<u8> {
    random_blob(&small_config(), 3, &Init::FAN_IN)
}

/// Re-seals a modified blob so the checksum passes and deeper checks are reached.
fn reseal(b: &mut [u8]) {
    let crc = crc32(&b[CHECKSUM_START..]);
    b[16..20].copy_from_slice(&crc.to_le_bytes());
}

fn load(b: &[u8]) -> Result<(), BlobError> {
    let aligned = AlignedBuf::from_bytes(b);
    Model::from_bytes(aligned.as_bytes()).map(|_| ())
}

fn entry(i: usize) -> usize {
    TABLE_OFFSET + 4 + ENTRY_SIZE * i
}

#[test]
fn the_valid_blob_loads() {
    assert_eq!(load(&blob()), Ok(()));
}

#[test]
fn truncated_at_every_length_is_an_error() {
    let b = blob();
    for len in 0..b.len() {
        match load(&b[..len]) {
            Err(BlobError::TooShort { .. }) | Err(BlobError::SizeMismatch { .. }) => {}
            other => panic!("truncated to {len} of {} bytes: {other:?}", b.len()),
        }
    }
}

#[test]
fn every_flipped_byte_is_caught() {
    let b = blob();
    for i in 0..b.len() {
        let mut c = b.clone();
        c[i] ^= 0x5A;
        assert!(load(&c).is_err(), "flip at byte {i} went unnoticed");
    }
}

#[test]
fn wrong_magic_and_version() {
    let mut b = blob();
    b[0] = b'X';
    assert_eq!(load(&b), Err(BlobError::BadMagic));
    let mut b = blob();
    b[8..10].copy_from_slice(&7u16.to_le_bytes());
    reseal(&mut b);
    assert_eq!(load(&b), Err(BlobError::UnsupportedVersion(7)));
}

#[test]
fn checksum_mismatch_reports_both_values() {
    let mut b = blob();
    let last = b.len() - 1;
    b[last] ^= 1;
    let err = load(&b).unwrap_err();
    assert!(matches!(err, BlobError::ChecksumMismatch { .. }));
    assert!(err.to_string().contains("checksum"), "{err}");
}

#[test]
fn wrong_shape_names_the_tensor() {
    let mut b = blob();
    // The first table entry is the PAP score vectors (K x E): claim one more row.
    let at = entry(0);
    let rows = u32::from_le_bytes(b[at + 4..at + 8].try_into().unwrap());
    b[at + 4..at + 8].copy_from_slice(&(rows + 1).to_le_bytes());
    reseal(&mut b);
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
    let mut b = blob();
    b[entry(1) + 2] = 2; // out_weight claims f32
    reseal(&mut b);
    assert!(matches!(
        load(&b),
        Err(BlobError::WrongDtype {
            tensor: TensorId::OUT_WEIGHT,
            ..
        })
    ));

    let mut b = blob();
    b[entry(0)..entry(0) + 2].copy_from_slice(&0x0777u16.to_le_bytes());
    reseal(&mut b);
    assert_eq!(load(&b), Err(BlobError::UnknownTensor { id: 0x0777 }));

    let mut b = blob();
    let first = b[entry(0)..entry(1)].to_vec();
    b[entry(1)..entry(2)].copy_from_slice(&first);
    reseal(&mut b);
    assert_eq!(
        load(&b),
        Err(BlobError::DuplicateTensor(TensorId::SCORE_VECTORS))
    );

    let mut b = blob();
    let at = entry(2) + 12;
    let off = u32::from_le_bytes(b[at..at + 4].try_into().unwrap());
    b[at..at + 4].copy_from_slice(&(off + 2).to_le_bytes());
    reseal(&mut b);
    assert!(matches!(load(&b), Err(BlobError::MisalignedTensor { .. })));

    let mut b = blob();
    let at = entry(3) + 12;
    b[at..at + 4].copy_from_slice(&(u32::MAX - 63).to_le_bytes());
    reseal(&mut b);
    assert!(matches!(load(&b), Err(BlobError::OutOfBounds { .. })));
}

#[test]
fn nan_weight_is_rejected() {
    let mut b = blob();
    let at = entry(0) + 12;
    let off = u32::from_le_bytes(b[at..at + 4].try_into().unwrap()) as usize;
    b[off..off + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    reseal(&mut b);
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
    let b = blob();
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
    let mut b = blob();
    // tokens (first u32 of the config record) = 0
    b[24..28].copy_from_slice(&0u32.to_le_bytes());
    reseal(&mut b);
    let err = load(&b).unwrap_err();
    assert!(err.to_string().contains("tokens"), "{err}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    /// Arbitrary edits to the header and table, re-sealed so the checksum passes: never a
    /// panic, and whatever loads still has a consistent config.
    #[test]
    fn resealed_header_edits_never_panic(edits in prop::collection::vec((0usize..400, any::<u8>()), 1..6)) {
        let mut b = blob();
        for (at, v) in edits {
            if CHECKSUM_START + at < b.len() {
                b[CHECKSUM_START + at] = v;
            }
        }
        reseal(&mut b);
        let aligned = AlignedBuf::from_bytes(&b);
        if let Ok(model) = Model::from_bytes(aligned.as_bytes()) {
            prop_assert!(model.config().validate().is_ok());
        }
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        let aligned = AlignedBuf::from_bytes(&bytes);
        let _ = Model::from_bytes(aligned.as_bytes());
    }
}
