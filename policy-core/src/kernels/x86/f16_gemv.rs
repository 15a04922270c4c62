//! The f16 GEMV for x86-64 (AVX2 + FMA + F16C), shaped by what limits it on the build machine
//! (AMD Zen, one core): the arithmetic, not the memory.
//!
//! - **Conversion.** `vcvtph2ps` runs on one pipe at 8 halves per 2 cycles, below the FMA
//!   rate. Half the weights therefore take a bit-exact integer route on other pipes: with
//!   `h` the f16 bits, the f32 with bits `sign(h) | (h & 0x7fff) << 13` is exactly
//!   `w * 2^-112` for every finite f16 (normals and subnormals alike), so FMA against
//!   `x * 2^112` forms exactly the product `w * x` that `vcvtph2ps` + FMA would. The integer
//!   route builds both 16-bit halves of that f32 (`(h >>arith 3) & 0x8fff` and `h << 13`) and
//!   interleaves them with `vpunpck{l,h}wd`, which leaves the lanes in the order
//!   `0-3, 8-11 | 4-7, 12-15`; `x` is copied once per call into that order, pre-scaled.
//!   The copy is allowed only while `|x| < 2^14` (so `x * 2^112` is finite and exact);
//!   otherwise every weight takes `vcvtph2ps`. Non-finite weights (which the blob reader
//!   refuses) would come out finite on the integer route.
//! - **Memory-level parallelism.** A single sequential stream reaches ~15 GB/s here, several
//!   far-apart streams ~24 GB/s. The rows are cut into four blocks and one row of each block
//!   is computed at once (the GEMV skeleton's row-block driver), with a software prefetch a
//!   few cache lines ahead in each stream.

use core::arch::x86_64::*;
use core::mem::MaybeUninit;

use half::f16;

use super::hsum;
use crate::kernels::gemv::RowKernel;
use crate::kernels::matrix::Matrix;

/// Columns handled per iteration: 16 by `vcvtph2ps`, 16 by the integer route.
const BLOCK: usize = 32;
/// The longest `x` the integer route copies (16 KiB of stack); longer rows use `vcvtph2ps`.
pub(super) const MAX_SCALED: usize = 4096;
/// Prefetch distance in bytes ahead of each row stream.
const PREFETCH: usize = 1024;
/// The bits of `2^112` as an f32, and the bound on `|x|` that keeps `x * 2^112` finite.
const SCALE_BITS: i32 = (127 + 112) << 23;
const X_LIMIT: f32 = 16384.0;

/// Fills `xs[..main]` for the mixed kernel: per block of 32, columns 0-15 as they are, columns
/// 16-31 times 2^112 in the unpack order. Returns false (and `xs` is not to be used) when some
/// `|x| >= 2^14` or is NaN.
///
/// # Safety
/// AVX2 must be available; `x` has at least `main` values, `xs` room for `main`, and `main`
/// is a multiple of 32.
#[target_feature(enable = "avx2,fma")]
unsafe fn scale_x(x: &[f32], main: usize, xs: &mut [MaybeUninit<f32>]) -> bool {
    // SAFETY: every offset below is `< main`, within both slices (the caller's contract).
    unsafe {
        let (xp, sp) = (x.as_ptr(), xs.as_mut_ptr() as *mut f32);
        let abs = _mm256_castsi256_ps(_mm256_set1_epi32(0x7fff_ffff));
        let limit = _mm256_set1_ps(X_LIMIT);
        let scale = _mm256_castsi256_ps(_mm256_set1_epi32(SCALE_BITS));
        let mut bad = _mm256_setzero_ps();
        let mut c = 0;
        while c < main {
            for k in 0..4 {
                let v = _mm256_loadu_ps(xp.add(c + 8 * k));
                // Not-less-than, unordered: true for NaN too.
                bad = _mm256_or_ps(
                    bad,
                    _mm256_cmp_ps(_mm256_and_ps(v, abs), limit, _CMP_NLT_UQ),
                );
            }
            _mm256_storeu_ps(sp.add(c), _mm256_loadu_ps(xp.add(c)));
            _mm256_storeu_ps(sp.add(c + 8), _mm256_loadu_ps(xp.add(c + 8)));
            // Columns 16-31: a = 16..24, b = 24..32 -> [a0-3, b0-3] and [a4-7, b4-7].
            let a = _mm256_mul_ps(_mm256_loadu_ps(xp.add(c + 16)), scale);
            let b = _mm256_mul_ps(_mm256_loadu_ps(xp.add(c + 24)), scale);
            _mm256_storeu_ps(sp.add(c + 16), _mm256_permute2f128_ps(a, b, 0x20));
            _mm256_storeu_ps(sp.add(c + 24), _mm256_permute2f128_ps(a, b, 0x31));
            c += BLOCK;
        }
        _mm256_movemask_ps(bad) == 0
    }
}

/// One block of 32 columns of one row into `acc`, against `xv` (the block of `xs`).
///
/// # Safety
/// The CPU features are available; `q` points at 32 readable halves.
#[inline]
#[target_feature(enable = "avx2,fma,f16c")]
unsafe fn block_mixed(q: *const u16, xv: &[__m256; 4], acc: &mut __m256) {
    // SAFETY: the reads stay within the 32 halves at `q`.
    unsafe {
        let mask = _mm256_set1_epi16(0x8fff_u16 as i16);
        let w0 = _mm256_cvtph_ps(_mm_loadu_si128(q as *const __m128i));
        let w1 = _mm256_cvtph_ps(_mm_loadu_si128(q.add(8) as *const __m128i));
        let h = _mm256_loadu_si256(q.add(16) as *const __m256i);
        let hi = _mm256_and_si256(_mm256_srai_epi16(h, 3), mask);
        let lo = _mm256_slli_epi16(h, 13);
        let w2 = _mm256_castsi256_ps(_mm256_unpacklo_epi16(lo, hi));
        let w3 = _mm256_castsi256_ps(_mm256_unpackhi_epi16(lo, hi));
        *acc = _mm256_fmadd_ps(w0, xv[0], *acc);
        *acc = _mm256_fmadd_ps(w1, xv[1], *acc);
        *acc = _mm256_fmadd_ps(w2, xv[2], *acc);
        *acc = _mm256_fmadd_ps(w3, xv[3], *acc);
    }
}

/// One block of 32 columns of one row, every weight through `vcvtph2ps`, `xv` as in `x`.
///
/// # Safety
/// As [`block_mixed`].
#[inline]
#[target_feature(enable = "avx2,fma,f16c")]
unsafe fn block_cvt(q: *const u16, xv: &[__m256; 4], acc: &mut __m256) {
    // SAFETY: the reads stay within the 32 halves at `q`.
    unsafe {
        for (k, x) in xv.iter().enumerate() {
            let w = _mm256_cvtph_ps(_mm_loadu_si128(q.add(8 * k) as *const __m128i));
            *acc = _mm256_fmadd_ps(w, *x, *acc);
        }
    }
}

/// Columns `main..cols` of one row: eight at a time through `vcvtph2ps`, then scalar.
///
/// # Safety
/// The CPU features are available; `row` has `cols` halves and `x` at least `cols` floats.
#[inline]
#[target_feature(enable = "avx2,fma,f16c")]
unsafe fn tail(row: &[f16], x: &[f32], main: usize, cols: usize) -> f32 {
    // SAFETY: offsets stay below `cols`, within `row` and `x`.
    unsafe {
        let (wp, xp) = (row.as_ptr() as *const u16, x.as_ptr());
        let mut acc = _mm256_setzero_ps();
        let mut c = main;
        while c + 8 <= cols {
            let w = _mm256_cvtph_ps(_mm_loadu_si128(wp.add(c) as *const __m128i));
            acc = _mm256_fmadd_ps(w, _mm256_loadu_ps(xp.add(c)), acc);
            c += 8;
        }
        let mut s = hsum(acc);
        while c < cols {
            s += row[c].to_f32() * x[c];
            c += 1;
        }
        s
    }
}

/// The sums `W[r] . x` of the `N` rows `first + k * stride`, all columns, the main part
/// through `block` against `xb`.
///
/// # Safety
/// The CPU features are available; `w` holds `rows * cols` halves with every listed row
/// inside, `x` and `xb` at least `cols` values (`xb` prepared for `block` up to `main`),
/// and `main <= cols` is a multiple of 32.
#[allow(clippy::too_many_arguments)]
#[inline]
#[target_feature(enable = "avx2,fma,f16c")]
unsafe fn rows_at_once<const N: usize, const MIXED: bool>(
    w: &[f16],
    cols: usize,
    main: usize,
    first: usize,
    stride: usize,
    x: &[f32],
    xb: *const f32,
) -> [f32; N] {
    // SAFETY: row `first + k * stride` is inside `w` for `k < N` (the caller's contract);
    // column offsets stay below `main <= cols`. Prefetches may point past the matrix: they
    // are built with `wrapping_add` and never dereferenced.
    unsafe {
        let wp = w.as_ptr() as *const u16;
        let ptr: [*const u16; N] = core::array::from_fn(|k| wp.add((first + k * stride) * cols));
        let mut acc = [_mm256_setzero_ps(); N];
        let mut c = 0;
        while c < main {
            let xv: [__m256; 4] = core::array::from_fn(|k| _mm256_loadu_ps(xb.add(c + 8 * k)));
            for k in 0..N {
                let q = ptr[k].add(c);
                _mm_prefetch((q as *const i8).wrapping_add(PREFETCH), _MM_HINT_T0);
                if MIXED {
                    block_mixed(q, &xv, &mut acc[k]);
                } else {
                    block_cvt(q, &xv, &mut acc[k]);
                }
            }
            c += BLOCK;
        }
        core::array::from_fn(|k| {
            let r = first + k * stride;
            let row = &w[r * cols..(r + 1) * cols];
            hsum(acc[k]) + tail(row, x, main, cols)
        })
    }
}

/// `x` as the kernel reads it: `xb` the scaled copy when `mixed`, else `x` itself.
pub(crate) struct Prepared<'x> {
    x: &'x [f32],
    xb: *const f32,
    mixed: bool,
}

/// The f16 GEMV on AVX2 + FMA + F16C.
pub(crate) struct F16Avx2;

impl RowKernel<f16> for F16Avx2 {
    const BLOCK: usize = BLOCK;
    const STREAMED: bool = true;
    type X<'x> = Prepared<'x>;

    #[target_feature(enable = "avx2,fma,f16c")]
    unsafe fn with_x<R>(
        m: &Matrix<'_, f16>,
        x: &[f32],
        main: usize,
        f: impl FnOnce(&Prepared<'_>) -> R,
    ) -> R {
        let mut scaled = [MaybeUninit::<f32>::uninit(); MAX_SCALED];
        // Small matrices do not repay the copy of `x`.
        let mixed = main <= MAX_SCALED
            && m.rows >= 8
            // SAFETY: the features are available, `x` has `cols >= main` values, `scaled`
            // room for `MAX_SCALED >= main`, and `main` is a multiple of 32.
            && unsafe { scale_x(x, main, &mut scaled) };
        let xb = if mixed {
            scaled.as_ptr() as *const f32
        } else {
            x.as_ptr()
        };
        f(&Prepared { x, xb, mixed })
    }

    #[inline]
    #[target_feature(enable = "avx2,fma,f16c")]
    unsafe fn rows<const N: usize>(
        m: &Matrix<'_, f16>,
        main: usize,
        first: usize,
        stride: usize,
        x: &Prepared<'_>,
    ) -> [f32; N] {
        let (w, cols) = (m.data, m.cols);
        // SAFETY: the listed rows are inside `w` (the caller's contract); `xb` is `scaled`,
        // filled up to `main`, when `mixed`, else `x`, which has `cols` values.
        unsafe {
            if x.mixed {
                rows_at_once::<N, true>(w, cols, main, first, stride, x.x, x.xb)
            } else {
                rows_at_once::<N, false>(w, cols, main, first, stride, x.x, x.xb)
            }
        }
    }
}
