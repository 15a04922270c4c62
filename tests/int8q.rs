//! int8q (dtype 4, format version 3): int8 weights over 15-bit integer activations. Its blob
//! is the int8 one with other dtype codes and version; an older or unknown code is a clear
//! error, never a panic; and its products are exact integer sums, so the host's dispatched
//! kernel gives the portable integer twin's bits through a whole model.

mod common;

use std::path::Path;

use checkpoint_import::model_config::ModelSpec;
use checkpoint_import::trainer_checkpoint::Checkpoint;
use common::blobs::{int8_everywhere, load, reseal_checksum, small_pap_config};
use policy_core::blob::{write, Dtype, TensorData, TensorId, ENTRY_SIZE, TABLE_OFFSET};
use policy_core::{AlignedBuf, BlobError, Model};
use quantize::{quantize_with, Plan};
use trace_parity::trace::{Trace, TraceDims};
use trace_parity::trace_replay::record;

/// The dtype byte of table entry `i` (entry: u16 id, u8 dtype, ...).
fn dtype_at(i: usize) -> usize {
    TABLE_OFFSET + 4 + ENTRY_SIZE * i + 2
}

fn demo() -> (ModelSpec, Checkpoint) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/fixtures/demo");
    (
        ModelSpec::load(&dir.join("config.json")).unwrap(),
        Checkpoint::load(&dir.join("checkpoint.safetensors")).unwrap(),
    )
}

#[test]
fn an_int8q_blob_is_the_int8_blob_with_dtype_4_at_version_3() {
    let (spec, ckpt) = demo();
    let c = &spec.config;
    let int8 = quantize_with(&spec, &ckpt, &Plan::default_int8(c))
        .unwrap()
        .blob;
    let int8q = quantize_with(&spec, &ckpt, &Plan::default_int8q(c))
        .unwrap()
        .blob;
    assert_eq!(int8[8..10], 2u16.to_le_bytes(), "no int8q: still version 2");
    assert_eq!(int8q[8..10], 3u16.to_le_bytes());
    assert_eq!(int8.len(), int8q.len());
    let plan = Plan::default_int8q(c);
    let mut differing = Vec::new();
    for (i, (a, b)) in int8.iter().zip(&int8q).enumerate() {
        if a != b && !(8..10).contains(&i) && !(16..20).contains(&i) {
            differing.push((i, *a, *b));
        }
    }
    let int8q_entries: Vec<usize> = (0..plan.dtypes.len())
        .filter(|&i| plan.dtypes[i].1 == Dtype::I8Q)
        .collect();
    assert!(int8q_entries.len() >= 2);
    let expected: Vec<(usize, u8, u8)> =
        int8q_entries.iter().map(|&i| (dtype_at(i), 3, 4)).collect();
    assert_eq!(differing, expected, "only the dtype bytes differ");
    let buf = AlignedBuf::from_bytes(&int8q);
    let model = Model::from_bytes(buf.as_bytes()).unwrap();
    assert_eq!(model.format_version(), 3);
    for (spec, (id, d)) in model.tensor_table().as_slice().iter().zip(&plan.dtypes) {
        assert_eq!((spec.id, spec.dtype), (*id, *d));
    }
}

/// Every weight matrix int8q, the rest f32, from `seed`.
fn int8q_everywhere(seed: u64) -> Vec<(TensorId, TensorData)> {
    let tensors = int8_everywhere(&small_pap_config(), seed);
    tensors
        .into_iter()
        .map(|(id, d)| match d {
            TensorData::I8 {
                rows,
                cols,
                values,
                scales,
            } => (
                id,
                TensorData::I8Q {
                    rows,
                    cols,
                    values,
                    scales,
                },
            ),
            d => (id, d),
        })
        .collect()
}

#[test]
fn int8q_needs_version_3_and_an_unknown_or_misplaced_code_is_refused() {
    let tensors = int8q_everywhere(5);
    let good = write(&small_pap_config(), &tensors).unwrap();
    assert_eq!(good[8..10], 3u16.to_le_bytes());
    assert_eq!(load(&good), Ok(()));
    let first_int8q = tensors
        .iter()
        .position(|(_, d)| matches!(d, TensorData::I8Q { .. }))
        .unwrap();
    let bias = tensors
        .iter()
        .position(|(_, d)| matches!(d, TensorData::F32 { .. }))
        .unwrap();
    // The same bytes marked version 2 (which knows no int8q), or 1.
    for version in [1u16, 2] {
        let mut b = good.clone();
        b[8..10].copy_from_slice(&version.to_le_bytes());
        reseal_checksum(&mut b);
        let err = load(&b).unwrap_err();
        assert!(
            matches!(err, BlobError::WrongDtype { found: 4, tensor, .. } if tensor == tensors[first_int8q].0),
            "version {version}: {err}"
        );
    }
    // An unknown code (5), and int8q on a tensor that must stay f32.
    for (entry, code) in [(first_int8q, 5u8), (bias, 4)] {
        let mut b = good.clone();
        b[dtype_at(entry)] = code;
        reseal_checksum(&mut b);
        let err = load(&b).unwrap_err();
        assert!(
            matches!(err, BlobError::WrongDtype { found, tensor, .. } if found == code && tensor == tensors[entry].0),
            "entry {entry} code {code}: {err}"
        );
        assert!(
            err.to_string().contains(&format!("{}", tensors[entry].0)),
            "{err}"
        );
    }
    // Every code in every entry: an error or a model, never a panic. A model only where the
    // bytes read as that dtype: its own code, 3 and 4 in a weight matrix (the same bytes),
    // or f16 / f32 of the same byte length (a small matrix: a 2 x 5 int8 one is 20 bytes,
    // as in f16).
    let spec = small_pap_config();
    let list = policy_core::blob::expected_tensors(&spec);
    for entry in 0..tensors.len() {
        let own = good[dtype_at(entry)];
        let int8 = matches!(tensors[entry].1, TensorData::I8Q { .. });
        let s = list.as_slice()[entry];
        let len = Dtype::I8.bytes(s.rows, s.cols);
        let alias = |code: u8| {
            int8 && matches!(code, 1 | 2)
                && Dtype::from_u8(code).unwrap().bytes(s.rows, s.cols) == len
        };
        for code in 0..=255u8 {
            let mut b = good.clone();
            b[dtype_at(entry)] = code;
            reseal_checksum(&mut b);
            let loads = load(&b).is_ok();
            let same_bytes = code == own || (int8 && (code == 3 || code == 4));
            assert!(
                loads == same_bytes || alias(code),
                "entry {entry} code {code}: {loads}"
            );
        }
    }
}

/// The demo fixture at the default int8q plan, replayed on its trace twice: through the
/// kernel this machine dispatches (AVX2's `vpmaddwd` on an AVX2 host, NEON's on AArch64) and
/// through the portable integer twin, every other kernel the same. The integer sums are
/// exact, so the logits and hidden states must be the same bits at every step.
#[test]
fn the_demo_int8q_logits_are_the_portable_integer_twins_bits() {
    let (spec, ckpt) = demo();
    let blob = quantize_with(&spec, &ckpt, &Plan::default_int8q(&spec.config))
        .unwrap()
        .blob;
    let buf = AlignedBuf::from_bytes(&blob);
    let model = Model::from_bytes(buf.as_bytes()).unwrap();
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/fixtures/demo");
    let trace = Trace::load(
        &dir.join("trace.safetensors"),
        &TraceDims::of(model.config()),
    )
    .unwrap();
    let backend = policy_core::backend();
    println!("int8q products: {}", backend.gemv.int8q);
    let fast = record(&model, &trace).unwrap();
    policy_core::bench_support::set_int8q_portable(true);
    let twin_backend = policy_core::backend().gemv.int8q;
    let twin = record(&model, &trace);
    policy_core::bench_support::set_int8q_portable(false);
    let twin = twin.unwrap();
    assert_eq!(twin_backend, policy_core::Target::Portable);
    assert_eq!(policy_core::backend(), backend, "switched back");
    assert_eq!(fast.steps, 200);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&fast.logits), bits(&twin.logits));
    assert_eq!(bits(&fast.hidden), bits(&twin.hidden));
    // On an AVX2 host the dispatch is the SIMD kernel, so the comparison compared two.
    if policy_core::Target::Avx2.available() {
        assert_eq!(backend.gemv.int8q, policy_core::Target::Avx2);
    }
}
