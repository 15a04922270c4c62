//! One canonical byte string per model (issue 12, item 5): the reader takes exactly the layout
//! the writer produces. Table entries in the config's order, each tensor at the previous one's
//! end rounded up to 64, every padding byte zero, the blob ending at its last tensor's padded
//! end. Each rule has a blob that breaks only it, re-sealed so the checksum passes.

mod common;

use std::path::Path;

use checkpoint_import::model_config::ModelSpec;
use checkpoint_import::trainer_checkpoint::Checkpoint;
use common::blobs::{
    int8_tensors, load, reseal_checksum, small_pap_blob, small_pap_config, Int8Values,
};
use policy_core::blob::{align_up, write, Dtype, TensorId, ENTRY_SIZE};
use policy_core::{BlobError, Config};
use quantize::{quantize_with, Plan, Precision};

/// Fixes the declared size and the checksum of an edited blob, so the layout checks are
/// what refuses it.
fn reseal(b: &mut [u8]) {
    let len = b.len() as u32;
    b[12..16].copy_from_slice(&len.to_le_bytes());
    reseal_checksum(b);
}

fn u32_at(b: &[u8], at: usize) -> usize {
    u32::from_le_bytes(b[at..at + 4].try_into().unwrap()) as usize
}

/// Where tensor-table entry `i` starts.
fn entry(i: usize) -> usize {
    88 + ENTRY_SIZE * i
}

/// Every table entry as (id, offset, length).
fn table(b: &[u8]) -> Vec<(TensorId, usize, usize)> {
    (0..u32_at(b, 84))
        .map(|i| {
            let at = entry(i);
            let id = u16::from_le_bytes([b[at], b[at + 1]]);
            (TensorId(id), u32_at(b, at + 12), u32_at(b, at + 16))
        })
        .collect()
}

/// The blob's tensors laid out again in `order` (a permutation of the table), each at the
/// previous one's end rounded up to 64, zero padding: the canonical layout of that order.
fn relayout(b: &[u8], order: &[usize]) -> Vec<u8> {
    let entries = table(b);
    let header = entry(entries.len());
    let mut out = b[..header].to_vec();
    let mut at = align_up(header);
    for (slot, &i) in order.iter().enumerate() {
        let (_, offset, len) = entries[i];
        let dst = entry(slot);
        out[dst..dst + ENTRY_SIZE].copy_from_slice(&b[entry(i)..entry(i) + ENTRY_SIZE]);
        out[dst + 12..dst + 16].copy_from_slice(&(at as u32).to_le_bytes());
        out.resize(at, 0);
        out.extend_from_slice(&b[offset..offset + len]);
        at = align_up(at + len);
    }
    out.resize(at, 0);
    reseal(&mut out);
    out
}

/// Every weight matrix int8 (value 1, scale 0.01), the rest f32 (0.01).
fn int8_blob(config: &Config) -> Vec<u8> {
    struct Constant;
    impl Int8Values for Constant {
        fn code(&mut self) -> i8 {
            1
        }
        fn scale(&mut self) -> f32 {
            0.01
        }
        fn wide(&mut self) -> f32 {
            0.01
        }
    }
    write(config, &int8_tensors(config, &mut Constant)).unwrap()
}

#[test]
fn the_writers_layout_is_the_canonical_one() {
    let b = small_pap_blob();
    let identity: Vec<usize> = (0..table(&b).len()).collect();
    assert_eq!(relayout(&b, &identity), b);
    assert_eq!(load(&b), Ok(()));
}

#[test]
fn padding_after_the_tensor_table_must_be_zero() {
    let mut b = small_pap_blob();
    let header = entry(table(&b).len());
    assert!(align_up(header) > header, "the test needs padding there");
    b[header + 1] = 0x20;
    reseal(&mut b);
    let err = load(&b).unwrap_err();
    assert_eq!(
        err,
        BlobError::NonZeroPadding {
            offset: header + 1,
            after: None
        }
    );
    assert!(
        err.to_string().contains(&format!("offset {}", header + 1)),
        "{err}"
    );
}

#[test]
fn padding_between_tensors_must_be_zero() {
    let b = small_pap_blob();
    let entries = table(&b);
    let (id, offset, len) = *entries[..entries.len() - 1]
        .iter()
        .find(|(_, o, l)| align_up(o + l) > o + l)
        .expect("a tensor followed by padding");
    let mut b = b.clone();
    let end = offset + len;
    b[end] = 1;
    reseal(&mut b);
    let err = load(&b).unwrap_err();
    assert_eq!(
        err,
        BlobError::NonZeroPadding {
            offset: end,
            after: Some(id)
        }
    );
    assert!(err.to_string().contains(&format!("offset {end}")), "{err}");
}

#[test]
fn padding_after_the_last_tensor_must_be_zero() {
    let mut b = small_pap_blob();
    let &(id, offset, len) = table(&b).last().unwrap();
    assert_eq!(id, TensorId::ACTIONS);
    assert!(b.len() > offset + len, "the test needs final padding");
    let last = b.len() - 1;
    b[last] = 0x80;
    reseal(&mut b);
    assert_eq!(
        load(&b),
        Err(BlobError::NonZeroPadding {
            offset: last,
            after: Some(TensorId::ACTIONS)
        })
    );
}

#[test]
fn int8_padding_before_the_scales_must_be_zero() {
    let config = small_pap_config();
    let mut b = int8_blob(&config);
    assert_eq!(load(&b), Ok(()));
    let (_, offset, _) = table(&b)
        .into_iter()
        .find(|(id, ..)| *id == TensorId::ACTION_EMBEDDING)
        .unwrap();
    // (A + 1) x action_embed_dim = 29 x 3 = 87 values: one padding byte before the scales.
    let values = (config.num_actions + 1) * config.action_embed_dim;
    assert_eq!(Dtype::i8_scales_at(values), values + 1);
    b[offset + values] = 7;
    reseal(&mut b);
    let err = load(&b).unwrap_err();
    assert_eq!(
        err,
        BlobError::NonZeroScalePadding {
            tensor: TensorId::ACTION_EMBEDDING,
            offset: offset + values
        }
    );
    assert!(
        err.to_string()
            .contains(&format!("offset {}", offset + values)),
        "{err}"
    );
}

#[test]
fn no_byte_may_trail_the_last_tensors_padding() {
    let b = small_pap_blob();
    for extra in [1, 64] {
        let mut longer = b.clone();
        longer.resize(b.len() + extra, 0);
        reseal(&mut longer);
        let err = load(&longer).unwrap_err();
        assert_eq!(
            err,
            BlobError::NonCanonicalSize {
                size: b.len() + extra,
                expected: b.len()
            }
        );
        assert!(
            err.to_string().contains(&format!("expected {}", b.len())),
            "{err}"
        );
    }
}

#[test]
fn the_final_padding_may_not_be_cut() {
    let b = small_pap_blob();
    let &(_, offset, len) = table(&b).last().unwrap();
    let mut shorter = b[..offset + len].to_vec();
    reseal(&mut shorter);
    assert_eq!(
        load(&shorter),
        Err(BlobError::NonCanonicalSize {
            size: offset + len,
            expected: b.len()
        })
    );
}

#[test]
fn a_gap_between_tensors_is_refused() {
    let b = small_pap_blob();
    let entries = table(&b);
    for k in [0, 3, entries.len() - 1] {
        // 64 zero bytes before tensor k's data, every later offset moved with it.
        let (id, offset, _) = entries[k];
        let mut gapped = b[..offset].to_vec();
        gapped.resize(offset + 64, 0);
        gapped.extend_from_slice(&b[offset..]);
        for i in k..entries.len() {
            let at = entry(i) + 12;
            let moved = (u32_at(&gapped, at) + 64) as u32;
            gapped[at..at + 4].copy_from_slice(&moved.to_le_bytes());
        }
        reseal(&mut gapped);
        let err = load(&gapped).unwrap_err();
        assert_eq!(
            err,
            BlobError::Gap {
                tensor: id,
                offset: offset + 64,
                expected: offset
            },
            "gap before entry {k}"
        );
        let shown = err.to_string();
        assert!(
            shown.contains(&format!("offset {}", offset + 64))
                && shown.contains(&format!("expected {offset}")),
            "{shown}"
        );
    }
}

#[test]
fn tensors_out_of_the_configs_order_are_refused() {
    let b = small_pap_blob();
    let entries = table(&b);
    let mut order: Vec<usize> = (0..entries.len()).collect();
    order.swap(1, 2);
    let swapped = relayout(&b, &order);
    assert_eq!(
        load(&swapped),
        Err(BlobError::OutOfOrder {
            tensor: entries[1].0,
            entry: 2,
            after: entries[2].0
        })
    );
    let shown = load(&swapped).unwrap_err().to_string();
    assert!(shown.contains(&format!("offset {}", entry(2))), "{shown}");
}

#[test]
fn overlapping_tensors_are_refused() {
    let mut b = small_pap_blob();
    let first = u32_at(&b, entry(0) + 12) as u32;
    b[entry(1) + 12..entry(1) + 16].copy_from_slice(&first.to_le_bytes());
    reseal(&mut b);
    assert_eq!(
        load(&b),
        Err(BlobError::Overlap {
            tensor: table(&b)[1].0
        })
    );
}

/// Version-1 blobs are still read, and held to the same layout: their writer produced it.
#[test]
fn version_1_blobs_follow_the_same_rules() {
    let mut v1 = small_pap_blob();
    v1[8..10].copy_from_slice(&1u16.to_le_bytes());
    reseal(&mut v1);
    assert_eq!(load(&v1), Ok(()));
    let last = v1.len() - 1;
    let mut padded = v1.clone();
    padded[last] = 1;
    reseal(&mut padded);
    assert!(matches!(
        load(&padded),
        Err(BlobError::NonZeroPadding { offset, .. }) if offset == last
    ));
    let mut longer = v1.clone();
    longer.resize(v1.len() + 64, 0);
    reseal(&mut longer);
    assert!(matches!(
        load(&longer),
        Err(BlobError::NonCanonicalSize { .. })
    ));
}

/// Every blob `quantize` writes from the committed fixtures, at every precision plan, is in
/// the canonical layout (laying it out again reproduces it byte for byte) and loads.
#[test]
fn every_fixture_quantises_to_a_canonical_blob() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/fixtures");
    let mut dirs: Vec<_> = std::fs::read_dir(&root)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("config.json").exists())
        .collect();
    dirs.sort();
    assert!(dirs.len() >= 10, "{} fixtures", dirs.len());
    for dir in &dirs {
        let spec = ModelSpec::load(&dir.join("config.json")).unwrap();
        let ckpt = Checkpoint::load(&dir.join("checkpoint.safetensors")).unwrap();
        for precision in [Precision::F16, Precision::Int8] {
            let plan = Plan::for_precision(&spec.config, precision);
            let q = quantize_with(&spec, &ckpt, &plan).unwrap();
            let identity: Vec<usize> = (0..table(&q.blob).len()).collect();
            let what = format!("{} at {precision:?}", dir.display());
            assert!(relayout(&q.blob, &identity) == q.blob, "{what}");
            assert_eq!(load(&q.blob), Ok(()), "{what}");
        }
    }
}
