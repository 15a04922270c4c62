//! AVX2 + FMA + F16C kernels for x86-64, after ggml's `vec_dot_f16`: F16C converts eight
//! weights at a time, FMA accumulates into independent f32 lanes, one reduction at the end.
//!
//! The public functions are safe: each checks `available()` and falls back to the portable
//! kernel, and each clamps its lengths before any pointer arithmetic, so the `unsafe` blocks
//! only ever read and write inside the slices they were given.

use core::arch::x86_64::*;

use half::f16;

use super::detected::Detected;
use super::portable;

static DETECTED: Detected = Detected::new();

/// Whether this CPU runs the AVX2 + FMA + F16C kernels.
pub fn available() -> bool {
    DETECTED.get(detect)
}

#[cfg(feature = "std")]
fn detect() -> bool {
    std::is_x86_feature_detected!("avx2")
        && std::is_x86_feature_detected!("fma")
        && std::is_x86_feature_detected!("f16c")
}

#[cfg(not(feature = "std"))]
fn detect() -> bool {
    cfg!(all(
        target_feature = "avx2",
        target_feature = "fma",
        target_feature = "f16c"
    ))
}

#[cfg(feature = "std")]
extern crate std;

/// The sum of a vector's eight lanes (one reduction, shared by every x86 kernel).
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(super) fn hsum(v: __m256) -> f32 {
    let lo = _mm256_castps256_ps128(v);
    let hi = _mm256_extractf128_ps(v, 1);
    let s = _mm_add_ps(lo, hi);
    let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
    let s = _mm_add_ss(s, _mm_shuffle_ps(s, s, 1));
    _mm_cvtss_f32(s)
}

/// `y = W x + b` (see `gemv_x86` for how). Weights are expected finite, as the blob reader
/// guarantees; a non-finite weight gives an unspecified (never undefined) result.
pub fn gemv(w: &[f16], rows: usize, cols: usize, x: &[f32], bias: &[f32], y: &mut [f32]) {
    let rows = rows.min(y.len());
    let fits = rows.checked_mul(cols).is_some_and(|n| n <= w.len());
    if !available() || cols == 0 || x.len() < cols || !fits {
        return portable::gemv(w, rows, cols, x, bias, y);
    }
    // SAFETY: the features were detected; `w` holds rows * cols values (no overflow), `x` at
    // least cols and `y` at least rows (all checked just above).
    unsafe { super::gemv_x86::gemv(w, rows, cols, x, bias, y) }
}

pub fn dot_f32(a: &[f32], b: &[f32]) -> f32 {
    if !available() {
        return portable::dot_f32(a, b);
    }
    let n = a.len().min(b.len());
    // SAFETY: features detected; both slices are cut to the common length.
    unsafe { dot_f32_avx2(&a[..n], &b[..n]) }
}

#[target_feature(enable = "avx2,fma")]
unsafe fn dot_f32_avx2(a: &[f32], b: &[f32]) -> f32 {
    // SAFETY: the safe wrapper checked the CPU features and cut every slice to the
    // lengths used below; all pointer offsets stay below those lengths.
    unsafe {
        let n = a.len().min(b.len());
        let (ap, bp) = (a.as_ptr(), b.as_ptr());
        let mut a0 = _mm256_setzero_ps();
        let mut a1 = _mm256_setzero_ps();
        let mut i = 0;
        while i + 16 <= n {
            a0 = _mm256_fmadd_ps(_mm256_loadu_ps(ap.add(i)), _mm256_loadu_ps(bp.add(i)), a0);
            a1 = _mm256_fmadd_ps(
                _mm256_loadu_ps(ap.add(i + 8)),
                _mm256_loadu_ps(bp.add(i + 8)),
                a1,
            );
            i += 16;
        }
        while i + 8 <= n {
            a0 = _mm256_fmadd_ps(_mm256_loadu_ps(ap.add(i)), _mm256_loadu_ps(bp.add(i)), a0);
            i += 8;
        }
        let mut s = hsum(_mm256_add_ps(a0, a1));
        while i < n {
            s += a[i] * b[i];
            i += 1;
        }
        s
    }
}

/// The reference `pool` is tested against (token by token, bit for bit).
#[cfg(test)]
pub fn scale_add(y: &mut [f32], s: f32, a: f32, x: &[f32]) {
    if !available() {
        return portable::scale_add(y, s, a, x);
    }
    let n = y.len().min(x.len());
    // SAFETY: features detected; both slices are cut to the common length.
    unsafe { scale_add_avx2(&mut y[..n], s, a, &x[..n]) }
}

#[cfg(test)]
#[target_feature(enable = "avx2,fma")]
unsafe fn scale_add_avx2(y: &mut [f32], s: f32, a: f32, x: &[f32]) {
    // SAFETY: the safe wrapper checked the CPU features and cut every slice to the
    // lengths used below; all pointer offsets stay below those lengths.
    unsafe {
        let n = y.len().min(x.len());
        let (yp, xp) = (y.as_mut_ptr(), x.as_ptr());
        let (sv, av) = (_mm256_set1_ps(s), _mm256_set1_ps(a));
        let mut i = 0;
        while i + 8 <= n {
            let yv = _mm256_mul_ps(_mm256_loadu_ps(yp.add(i)), sv);
            _mm256_storeu_ps(
                yp.add(i),
                _mm256_fmadd_ps(av, _mm256_loadu_ps(xp.add(i)), yv),
            );
            i += 8;
        }
        while i < n {
            y[i] = s * y[i] + a * x[i];
            i += 1;
        }
    }
}

pub fn f16_le_to_f32(src: &[u8], dst: &mut [f32]) {
    if !available() || cfg!(target_endian = "big") {
        return portable::f16_le_to_f32(src, dst);
    }
    let n = dst.len().min(src.len() / 2);
    // SAFETY: features detected; `src` holds at least 2 n bytes and `dst` n values.
    unsafe { f16_le_to_f32_f16c(&src[..2 * n], &mut dst[..n]) }
}

#[target_feature(enable = "avx2,f16c")]
unsafe fn f16_le_to_f32_f16c(src: &[u8], dst: &mut [f32]) {
    // SAFETY: the safe wrapper checked the CPU features and cut every slice to the
    // lengths used below; all pointer offsets stay below those lengths.
    unsafe {
        let n = dst.len().min(src.len() / 2);
        let (sp, dp) = (src.as_ptr(), dst.as_mut_ptr());
        let mut i = 0;
        while i + 8 <= n {
            _mm256_storeu_ps(
                dp.add(i),
                _mm256_cvtph_ps(_mm_loadu_si128(sp.add(2 * i) as *const __m128i)),
            );
            i += 8;
        }
        while i < n {
            dst[i] = f16::from_le_bytes([src[2 * i], src[2 * i + 1]]).to_f32();
            i += 1;
        }
    }
}

/// [`portable::xor_read`] with AVX2 loads and a software prefetch ahead in each stream.
pub fn xor_read(bytes: &[u8]) -> u64 {
    if !available() {
        return portable::xor_read(bytes);
    }
    let part = bytes.len() / portable::READ_STREAMS / 64 * 64;
    // SAFETY: features detected; the kernel reads `READ_STREAMS` parts of `part` bytes, all
    // inside `bytes`.
    let words = unsafe { xor_read_avx2(bytes, part) };
    words ^ portable::xor_words(&bytes[portable::READ_STREAMS * part..])
}

#[target_feature(enable = "avx2")]
unsafe fn xor_read_avx2(bytes: &[u8], part: usize) -> u64 {
    const S: usize = portable::READ_STREAMS;
    const AHEAD: usize = 512;
    // SAFETY: `S * part <= bytes.len()` and `part` is a multiple of 64, so every 64-byte load
    // at `s * part + i`, `i < part`, is inside `bytes`; prefetch addresses are computed with
    // `wrapping_add` and never dereferenced.
    unsafe {
        let p = bytes.as_ptr();
        let mut acc = [_mm256_setzero_si256(); S];
        let mut i = 0;
        while i < part {
            for (s, a) in acc.iter_mut().enumerate() {
                let q = p.add(s * part + i);
                _mm_prefetch(q.wrapping_add(AHEAD) as *const i8, _MM_HINT_T0);
                let v0 = _mm256_loadu_si256(q as *const __m256i);
                let v1 = _mm256_loadu_si256(q.add(32) as *const __m256i);
                *a = _mm256_xor_si256(*a, _mm256_xor_si256(v0, v1));
            }
            i += 64;
        }
        let mut all = _mm256_setzero_si256();
        for a in acc {
            all = _mm256_xor_si256(all, a);
        }
        let mut lanes = [0u64; 4];
        _mm256_storeu_si256(lanes.as_mut_ptr() as *mut __m256i, all);
        lanes.iter().fold(0, |x, y| x ^ y)
    }
}

/// [`portable::all_finite`], 32 values per step.
pub fn all_finite(v: &[f32]) -> bool {
    if !available() {
        return portable::all_finite(v);
    }
    // SAFETY: features detected.
    unsafe { all_finite_avx2(v) }
}

#[target_feature(enable = "avx2")]
unsafe fn all_finite_avx2(v: &[f32]) -> bool {
    let n = v.len();
    let p = v.as_ptr();
    let abs = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fff_ffff));
    let inf = _mm256_set1_ps(f32::INFINITY);
    let mut bad = _mm256_setzero_ps();
    let mut i = 0;
    // SAFETY: every load is at an offset `i + 8 * k + 8 <= n = v.len()`.
    unsafe {
        while i + 32 <= n {
            for k in 0..4 {
                let x = _mm256_and_ps(_mm256_loadu_ps(p.add(i + 8 * k)), abs);
                // Not-less-than infinity, unordered: true for infinity and NaN.
                bad = _mm256_or_ps(bad, _mm256_cmp_ps(x, inf, _CMP_NLT_UQ));
            }
            i += 32;
        }
    }
    _mm256_movemask_ps(bad) == 0 && portable::all_finite(&v[i..])
}
