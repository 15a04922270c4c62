//! Portable kernels: plain Rust, four independent f32 accumulators per dot product (the same
//! association as the SIMD path's lanes, so results agree closely), any target: the twin of
//! every other kernel, and the `Portable` line of every table. They are what a Cortex-M runs
//! today, so the inner loops are written for an in-order FPU: fixed-size chunks (no bounds
//! checks), four independent sums, f16 widened by the FPU where it can
//! ([`super::arm::f16_widen`]), the same bits as `half`'s software conversion, and each int8
//! widened exactly to f32 (`vcvt` from an integer register), the row scale applied once,
//! after the sum.

use half::f16;

#[cfg(arm_f16_convert)]
use super::arm::f16_widen as f16_arm;

/// The portable kernel of every operation: each output one dot product (its `RowKernel`,
/// `TileKernel` and `ScoreKernel` sit with those traits, in `gemv.rs`, `gemm.rs` and
/// `attention.rs`).
pub(crate) struct Portable;

/// Four f16 widened to f32.
#[inline(always)]
fn widen4(w: &[f16; 4]) -> [f32; 4] {
    #[cfg(arm_f16_convert)]
    {
        let word = |i: usize| u32::from(w[i].to_bits()) | (u32::from(w[i + 1].to_bits()) << 16);
        let [a, b] = f16_arm::widen_pair(word(0));
        let [c, d] = f16_arm::widen_pair(word(2));
        [a, b, c, d]
    }
    #[cfg(not(arm_f16_convert))]
    w.map(f16::to_f32)
}

/// One f16 widened to f32.
#[inline(always)]
fn widen(h: f16) -> f32 {
    #[cfg(arm_f16_convert)]
    {
        f16_arm::widen_pair(u32::from(h.to_bits()))[0]
    }
    #[cfg(not(arm_f16_convert))]
    h.to_f32()
}

pub fn dot_f16(w: &[f16], x: &[f32]) -> f32 {
    let n = w.len().min(x.len());
    let (w, x) = (&w[..n], &x[..n]);
    let mut acc = [0f32; 4];
    let (wc, wt) = w.as_chunks::<4>();
    let (xc, xt) = x.as_chunks::<4>();
    for (a, b) in wc.iter().zip(xc) {
        let a = widen4(a);
        for l in 0..4 {
            acc[l] += a[l] * b[l];
        }
    }
    let mut sum = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (a, b) in wt.iter().zip(xt) {
        sum += widen(*a) * b;
    }
    sum
}

/// `sum_c q[c] x[c]` in f32, four accumulators, the tail added last.
pub fn dot_i8(q: &[i8], x: &[f32]) -> f32 {
    let n = q.len().min(x.len());
    let (q, x) = (&q[..n], &x[..n]);
    let mut acc = [0f32; 4];
    let mut qc = q.chunks_exact(4);
    let mut xc = x.chunks_exact(4);
    for (a, b) in (&mut qc).zip(&mut xc) {
        for l in 0..4 {
            acc[l] += f32::from(a[l]) * b[l];
        }
    }
    let mut sum = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (a, b) in qc.remainder().iter().zip(xc.remainder()) {
        sum += f32::from(*a) * b;
    }
    sum
}

pub fn dot_f32(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0f32; 4];
    let (ac, at) = a.as_chunks::<4>();
    let (bc, bt) = b.as_chunks::<4>();
    for (p, q) in ac.iter().zip(bc) {
        for l in 0..4 {
            acc[l] += p[l] * q[l];
        }
    }
    let mut sum = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (p, q) in at.iter().zip(bt) {
        sum += p * q;
    }
    sum
}

pub fn scale_add(y: &mut [f32], s: f32, a: f32, x: &[f32]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi = s * *yi + a * xi;
    }
}

pub fn f16_le_to_f32(src: &[u8], dst: &mut [f32]) {
    let n = dst.len().min(src.len() / 2);
    let (src, dst) = (&src[..2 * n], &mut dst[..n]);
    let (sc, st) = src.as_chunks::<4>();
    let (dc, dt) = dst.as_chunks_mut::<2>();
    for (d, s) in dc.iter_mut().zip(sc) {
        #[cfg(arm_f16_convert)]
        {
            *d = f16_arm::widen_pair(u32::from_le_bytes(*s));
        }
        #[cfg(not(arm_f16_convert))]
        {
            *d = [
                f16::from_le_bytes([s[0], s[1]]).to_f32(),
                f16::from_le_bytes([s[2], s[3]]).to_f32(),
            ];
        }
    }
    for (d, s) in dt.iter_mut().zip(st.as_chunks::<2>().0) {
        *d = widen(f16::from_le_bytes(*s));
    }
}

/// Parts a [`xor_read`] streams at once: one sequential stream does not reach a core's
/// memory bandwidth, several far-apart ones do.
pub const READ_STREAMS: usize = 8;

/// The XOR of the little-endian 8-byte words of the `READ_STREAMS` parts of `part` bytes
/// that start `bytes`, read in far-apart streams (as far as `bytes` reaches).
pub fn xor_parts(bytes: &[u8], part: usize) -> u64 {
    let part = part.min(bytes.len() / READ_STREAMS) / 64 * 64;
    let mut acc = [[0u64; 8]; READ_STREAMS];
    let parts: [&[u8]; READ_STREAMS] = core::array::from_fn(|s| &bytes[s * part..(s + 1) * part]);
    let mut i = 0;
    while i < part {
        for (a, p) in acc.iter_mut().zip(parts.iter()) {
            for (l, w) in a.iter_mut().zip(p[i..i + 64].chunks_exact(8)) {
                *l ^= u64::from_le_bytes(w.try_into().unwrap_or([0; 8]));
            }
        }
        i += 64;
    }
    acc.iter().flatten().fold(0, |x, y| x ^ y)
}

#[cfg(any(feature = "bench", test))]
/// XOR of the little-endian 8-byte words of `bytes`, a last partial word zero-padded.
pub fn xor_words(bytes: &[u8]) -> u64 {
    let mut chunks = bytes.chunks_exact(8);
    let mut acc = 0;
    for c in &mut chunks {
        acc ^= u64::from_le_bytes(c.try_into().unwrap_or([0; 8]));
    }
    let mut last = [0u8; 8];
    last[..chunks.remainder().len()].copy_from_slice(chunks.remainder());
    acc ^ u64::from_le_bytes(last)
}

/// `out[i * n + j] = a_i . b_j` for the `k`-long rows of `a` (m of them) and `b` (n), as far
/// as `out` reaches: the scores skeleton's fallback.
pub fn scores(a: &[f32], b: &[f32], k: usize, out: &mut [f32]) {
    if k == 0 {
        return;
    }
    let n = b.len() / k;
    for (i, ai) in a.chunks_exact(k).enumerate() {
        for (j, bj) in b.chunks_exact(k).enumerate() {
            if let Some(o) = out.get_mut(i * n + j) {
                *o = dot_f32(ai, bj);
            }
        }
    }
}

/// For t = 0, 1, ... in turn: `g = s[t] * g + w[t] * b_t` over the rows `b_t` of `b` (each
/// `g.len()` long), a missing `s[t]` being 1: what [`scale_add`] does one token at a time.
pub fn pool(g: &mut [f32], s: &[f32], w: &[f32], b: &[f32]) {
    let k = g.len();
    if k == 0 {
        return;
    }
    for (t, (wt, bt)) in w.iter().zip(b.chunks_exact(k)).enumerate() {
        scale_add(g, s.get(t).copied().unwrap_or(1.0), *wt, bt);
    }
}

/// `dst = src` over the common length.
pub fn copy_f32(dst: &mut [f32], src: &[f32]) {
    let n = dst.len().min(src.len());
    dst[..n].copy_from_slice(&src[..n]);
}

/// Whether every value is finite (no NaN, no infinity).
pub fn all_finite(v: &[f32]) -> bool {
    // Without a short-circuit per value, so that it vectorises.
    v.iter().fold(true, |ok, x| ok & x.is_finite())
}
