//! AVX2 (+ F16C) kernels of the vector operations: f16 bytes to f32, the finite check, the
//! weights' read floor, and the scale-and-add the pooling kernel is tested against. Each
//! gets slices its dispatcher has already cut to the lengths it uses.

use core::arch::x86_64::*;

use half::f16;

use crate::kernels::portable::{self, READ_STREAMS};

/// `y = s * y + a * x` over the common length: the reference the pooling kernel is tested
/// against (token by token, bit for bit).
///
/// # Safety
/// AVX2 and FMA are available.
#[cfg(test)]
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn scale_add(y: &mut [f32], s: f32, a: f32, x: &[f32]) {
    // SAFETY: every pointer offset stays below the common length of `y` and `x`.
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

/// Little-endian f16 bytes to f32, eight at a time through F16C.
///
/// # Safety
/// AVX2 and F16C are available.
#[target_feature(enable = "avx2,f16c")]
pub(crate) unsafe fn f16_le_to_f32(src: &[u8], dst: &mut [f32]) {
    // SAFETY: `n` values fit both slices; every pointer offset stays below `n` values.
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

/// The XOR of the `READ_STREAMS` parts of `part` bytes at the start of `bytes` with AVX2
/// loads and a software prefetch ahead in each stream.
///
/// # Safety
/// AVX2 is available; `READ_STREAMS * part <= bytes.len()` and `part` is a multiple of 64.
#[target_feature(enable = "avx2")]
pub(crate) unsafe fn xor_parts(bytes: &[u8], part: usize) -> u64 {
    const S: usize = READ_STREAMS;
    const AHEAD: usize = 512;
    // SAFETY: `S * part <= bytes.len()` and `part` is a multiple of 64 (the caller's
    // contract), so every 64-byte load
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

/// Whether every value is finite, 32 values per step.
///
/// # Safety
/// AVX2 is available.
#[target_feature(enable = "avx2")]
pub(crate) unsafe fn all_finite(v: &[f32]) -> bool {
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
