//! The int8q GEMV for x86-64 (int8 weights over 15-bit integer activations,
//! `int16_activations.rs`): an [`IntSums`] that [`Int16`] drives, so its sums are the exact
//! integers every other int8q kernel computes (the Cortex-M's `SMLAD` / `VMLADAVA`, AArch64's
//! `SDOT` / `SMLAL`) and the host gives a target's bits. Per 16 columns of a row: one
//! `vpmovsxbw` (sixteen int8 weights to int16 lanes) and one `vpmaddwd` (sixteen 16 x 16
//! products, pairs added, into eight 32-bit lanes) against one load of `x` shared by four
//! rows. Exact: a pair is at most `2 * 128 * 16383 < 2^22`, and a chunk's lanes together at
//! most `CHUNK * 128 * 16383 < 2^31`, so no 32-bit add wraps.

use core::arch::x86_64::*;

use crate::kernels::int16_activations::{Int16, IntSums};

/// The int8q GEMV on AVX2.
pub(crate) type I8qAvx2 = Int16<Madd>;

/// Its inner loop, `vpmaddwd`.
pub(crate) struct Madd;

impl IntSums for Madd {
    const BLOCK: usize = 16;

    unsafe fn sums4(rows: [*const i8; 4], q: *const i16, len: usize) -> [i32; 4] {
        // SAFETY: AVX2 is there and the pointers and `len` are as `sums4` requires (our
        // contract).
        unsafe { sums4_avx2(rows, q, len) }
    }
}

/// # Safety
/// AVX2 is available; each row's `len` bytes and `q`'s `len` values are readable; `len` is a
/// multiple of 16.
#[target_feature(enable = "avx2")]
unsafe fn sums4_avx2(rows: [*const i8; 4], q: *const i16, len: usize) -> [i32; 4] {
    let mut acc = [_mm256_setzero_si256(); 4];
    let mut c = 0;
    while c < len {
        // SAFETY: columns `c..c + 16` of `q` and of each row are readable (`c + 16 <= len`,
        // our contract); the loads are unaligned.
        unsafe {
            let x = _mm256_loadu_si256(q.add(c).cast());
            for (a, row) in acc.iter_mut().zip(rows) {
                let w = _mm256_cvtepi8_epi16(_mm_loadu_si128(row.add(c).cast()));
                *a = _mm256_add_epi32(*a, _mm256_madd_epi16(w, x));
            }
        }
        c += 16;
    }
    acc.map(|a| {
        let s = _mm_add_epi32(_mm256_castsi256_si128(a), _mm256_extracti128_si256(a, 1));
        let s = _mm_add_epi32(s, _mm_shuffle_epi32(s, 0b01_00_11_10));
        let s = _mm_add_epi32(s, _mm_shuffle_epi32(s, 0b10_11_00_01));
        _mm_cvtsi128_si32(s)
    })
}
