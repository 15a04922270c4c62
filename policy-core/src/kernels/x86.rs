//! AVX2 + FMA + F16C kernels for x86-64, after ggml's `vec_dot_f16`: F16C converts eight
//! weights at a time, FMA accumulates into independent f32 lanes, one reduction at the end.
//!
//! The public functions are safe: each checks `available()` and falls back to the portable
//! kernel, and each clamps its lengths before any pointer arithmetic, so the `unsafe` blocks
//! only ever read and write inside the slices they were given.

use core::arch::x86_64::*;
use core::sync::atomic::{AtomicU8, Ordering};

use half::f16;

use super::portable;

const UNKNOWN: u8 = 0;
const YES: u8 = 1;
const NO: u8 = 2;
static DETECTED: AtomicU8 = AtomicU8::new(UNKNOWN);

/// Whether this CPU runs the AVX2 + FMA + F16C kernels.
pub fn available() -> bool {
    match DETECTED.load(Ordering::Relaxed) {
        YES => true,
        NO => false,
        _ => {
            let yes = detect();
            DETECTED.store(if yes { YES } else { NO }, Ordering::Relaxed);
            yes
        }
    }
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

#[inline]
#[target_feature(enable = "avx2,fma")]
fn hsum(v: __m256) -> f32 {
    let lo = _mm256_castps256_ps128(v);
    let hi = _mm256_extractf128_ps(v, 1);
    let s = _mm_add_ps(lo, hi);
    let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
    let s = _mm_add_ss(s, _mm_shuffle_ps(s, s, 1));
    _mm_cvtss_f32(s)
}

/// `y = W x + b`, four rows at a time so each load of `x` feeds four FMAs.
pub fn gemv(w: &[f16], rows: usize, cols: usize, x: &[f32], bias: &[f32], y: &mut [f32]) {
    let rows = rows.min(y.len());
    if !available() || cols == 0 || x.len() < cols || w.len() < rows * cols {
        return portable::gemv(w, rows, cols, x, bias, y);
    }
    // SAFETY: the features were detected; `w` holds rows * cols values, `x` at least cols and
    // `y` at least rows (all checked just above).
    unsafe { gemv_avx2(w, rows, cols, x, bias, y) }
}

#[target_feature(enable = "avx2,fma,f16c")]
unsafe fn gemv_avx2(w: &[f16], rows: usize, cols: usize, x: &[f32], bias: &[f32], y: &mut [f32]) {
    // SAFETY: the safe wrapper checked the CPU features and cut every slice to the
    // lengths used below; all pointer offsets stay below those lengths.
    unsafe {
        let wp = w.as_ptr() as *const u16;
        let xp = x.as_ptr();
        let full = cols / 8 * 8;
        let mut r = 0;
        while r + 4 <= rows {
            let (r0, r1, r2, r3) = (
                wp.add(r * cols),
                wp.add((r + 1) * cols),
                wp.add((r + 2) * cols),
                wp.add((r + 3) * cols),
            );
            let mut a0 = _mm256_setzero_ps();
            let mut a1 = _mm256_setzero_ps();
            let mut a2 = _mm256_setzero_ps();
            let mut a3 = _mm256_setzero_ps();
            let mut c = 0;
            while c < full {
                let xv = _mm256_loadu_ps(xp.add(c));
                a0 = _mm256_fmadd_ps(
                    _mm256_cvtph_ps(_mm_loadu_si128(r0.add(c) as *const __m128i)),
                    xv,
                    a0,
                );
                a1 = _mm256_fmadd_ps(
                    _mm256_cvtph_ps(_mm_loadu_si128(r1.add(c) as *const __m128i)),
                    xv,
                    a1,
                );
                a2 = _mm256_fmadd_ps(
                    _mm256_cvtph_ps(_mm_loadu_si128(r2.add(c) as *const __m128i)),
                    xv,
                    a2,
                );
                a3 = _mm256_fmadd_ps(
                    _mm256_cvtph_ps(_mm_loadu_si128(r3.add(c) as *const __m128i)),
                    xv,
                    a3,
                );
                c += 8;
            }
            let mut s = [hsum(a0), hsum(a1), hsum(a2), hsum(a3)];
            for (i, si) in s.iter_mut().enumerate() {
                let row = &w[(r + i) * cols..(r + i + 1) * cols];
                for cc in full..cols {
                    *si += row[cc].to_f32() * x[cc];
                }
                *si += bias.get(r + i).copied().unwrap_or(0.0);
            }
            y[r..r + 4].copy_from_slice(&s);
            r += 4;
        }
        while r < rows {
            y[r] = dot_f16_avx2(&w[r * cols..(r + 1) * cols], &x[..cols])
                + bias.get(r).copied().unwrap_or(0.0);
            r += 1;
        }
    }
}

/// `sum w[i] x[i]` with f16 `w`.
pub fn dot_f16(w: &[f16], x: &[f32]) -> f32 {
    if !available() {
        return portable::dot_f16(w, x);
    }
    let n = w.len().min(x.len());
    // SAFETY: features detected; both slices are cut to the common length.
    unsafe { dot_f16_avx2(&w[..n], &x[..n]) }
}

#[target_feature(enable = "avx2,fma,f16c")]
unsafe fn dot_f16_avx2(w: &[f16], x: &[f32]) -> f32 {
    // SAFETY: the safe wrapper checked the CPU features and cut every slice to the
    // lengths used below; all pointer offsets stay below those lengths.
    unsafe {
        let n = w.len().min(x.len());
        let (wp, xp) = (w.as_ptr() as *const u16, x.as_ptr());
        let mut a0 = _mm256_setzero_ps();
        let mut a1 = _mm256_setzero_ps();
        let mut i = 0;
        while i + 16 <= n {
            let w0 = _mm256_cvtph_ps(_mm_loadu_si128(wp.add(i) as *const __m128i));
            let w1 = _mm256_cvtph_ps(_mm_loadu_si128(wp.add(i + 8) as *const __m128i));
            a0 = _mm256_fmadd_ps(w0, _mm256_loadu_ps(xp.add(i)), a0);
            a1 = _mm256_fmadd_ps(w1, _mm256_loadu_ps(xp.add(i + 8)), a1);
            i += 16;
        }
        while i + 8 <= n {
            let w0 = _mm256_cvtph_ps(_mm_loadu_si128(wp.add(i) as *const __m128i));
            a0 = _mm256_fmadd_ps(w0, _mm256_loadu_ps(xp.add(i)), a0);
            i += 8;
        }
        let mut s = hsum(_mm256_add_ps(a0, a1));
        while i < n {
            s += w[i].to_f32() * x[i];
            i += 1;
        }
        s
    }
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

pub fn scale_add(y: &mut [f32], s: f32, a: f32, x: &[f32]) {
    if !available() {
        return portable::scale_add(y, s, a, x);
    }
    let n = y.len().min(x.len());
    // SAFETY: features detected; both slices are cut to the common length.
    unsafe { scale_add_avx2(&mut y[..n], s, a, &x[..n]) }
}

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
