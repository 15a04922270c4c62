//! Int8-weight GEMV and GEMM for x86-64, one kernel over the vector width: AVX2 (eight f32
//! lanes) and AVX-512F (sixteen). Measured on the paper CAP K=4 agent's matrices (a 2-core
//! Xeon with AVX-512), the AVX2 width stays ~1.3-1.6x above reading the int8 bytes once while
//! AVX-512 comes within ~1.05-1.4x: sign-extending sixteen bytes per `vpmovsxbd` halves the
//! widening work per weight. (The f16 GEMV gains nothing from the width there: it is bound by
//! the bytes, so it has no AVX-512 form.)
//!
//! Each group of `LANES` weights is sign-extended (`vpmovsxbd`) and converted (`vcvtdq2ps`)
//! exactly to f32, then FMA'd against f32 activations: the products are the portable
//! kernel's, only the association of the sum differs. The row scale multiplies the finished
//! sum, as in the portable kernel. Half the bytes of f16 per weight, and no F16C conversion
//! on the one port it has; like the f16 GEMV, four far-apart rows stream at once.

use core::arch::x86_64::*;
use core::marker::PhantomData;

use super::hsum;
use crate::kernels::gemm::TileKernel;
use crate::kernels::gemv::RowKernel;
use crate::kernels::matrix::Matrix;
use crate::kernels::portable::dot_i8;

/// Prefetch distance in bytes ahead of each row stream.
const PREFETCH: usize = 512;

/// One vector width's f32 lanes: what the kernel needs of it. Every method is
/// `#[inline(always)]` into the kernel's `#[target_feature]` entry points of that width.
pub(crate) trait Lanes {
    type V: Copy;
    /// f32 lanes per vector.
    const LANES: usize;

    /// # Safety
    /// The width's features are available.
    unsafe fn zero() -> Self::V;
    /// `LANES` f32 at `p`.
    ///
    /// # Safety
    /// The width's features are available and `LANES` f32 at `p` are readable.
    unsafe fn load(p: *const f32) -> Self::V;
    /// `LANES` int8 weights at `q`, exactly as f32.
    ///
    /// # Safety
    /// The width's features are available and `LANES` bytes at `q` are readable.
    unsafe fn widen(q: *const i8) -> Self::V;
    /// `a * b + c`, fused.
    ///
    /// # Safety
    /// The width's features are available.
    unsafe fn fmadd(a: Self::V, b: Self::V, c: Self::V) -> Self::V;
    /// The sum of `a + b`'s lanes.
    ///
    /// # Safety
    /// The width's features are available.
    unsafe fn reduce(a: Self::V, b: Self::V) -> f32;
}

/// Eight lanes: AVX2 + FMA.
pub(crate) struct Avx2;

impl Lanes for Avx2 {
    type V = __m256;
    const LANES: usize = 8;

    #[inline(always)]
    unsafe fn zero() -> __m256 {
        // SAFETY: AVX is there (the caller's contract).
        unsafe { _mm256_setzero_ps() }
    }

    #[inline(always)]
    unsafe fn load(p: *const f32) -> __m256 {
        // SAFETY: the caller's contract: the features, eight readable f32.
        unsafe { _mm256_loadu_ps(p) }
    }

    #[inline(always)]
    unsafe fn widen(q: *const i8) -> __m256 {
        // SAFETY: the caller's contract: the features, eight readable bytes.
        unsafe { _mm256_cvtepi32_ps(_mm256_cvtepi8_epi32(_mm_loadl_epi64(q as *const __m128i))) }
    }

    #[inline(always)]
    unsafe fn fmadd(a: __m256, b: __m256, c: __m256) -> __m256 {
        // SAFETY: FMA is there (the caller's contract).
        unsafe { _mm256_fmadd_ps(a, b, c) }
    }

    #[inline(always)]
    unsafe fn reduce(a: __m256, b: __m256) -> f32 {
        // SAFETY: AVX2 and FMA are there (the caller's contract).
        unsafe { hsum(_mm256_add_ps(a, b)) }
    }
}

/// Sixteen lanes: AVX-512F.
pub(crate) struct Avx512;

impl Lanes for Avx512 {
    type V = __m512;
    const LANES: usize = 16;

    #[inline(always)]
    unsafe fn zero() -> __m512 {
        // SAFETY: AVX-512F is there (the caller's contract).
        unsafe { _mm512_setzero_ps() }
    }

    #[inline(always)]
    unsafe fn load(p: *const f32) -> __m512 {
        // SAFETY: the caller's contract: the feature, sixteen readable f32.
        unsafe { _mm512_loadu_ps(p) }
    }

    #[inline(always)]
    unsafe fn widen(q: *const i8) -> __m512 {
        // SAFETY: the caller's contract: the feature, sixteen readable bytes.
        unsafe { _mm512_cvtepi32_ps(_mm512_cvtepi8_epi32(_mm_loadu_si128(q as *const __m128i))) }
    }

    #[inline(always)]
    unsafe fn fmadd(a: __m512, b: __m512, c: __m512) -> __m512 {
        // SAFETY: AVX-512F is there (the caller's contract).
        unsafe { _mm512_fmadd_ps(a, b, c) }
    }

    #[inline(always)]
    unsafe fn reduce(a: __m512, b: __m512) -> f32 {
        // SAFETY: AVX-512F is there (the caller's contract).
        unsafe { _mm512_reduce_add_ps(_mm512_add_ps(a, b)) }
    }
}

/// The sums of `N` rows (`first + k * stride`) with `x`: `4 * LANES` columns per step into
/// two accumulators per row, the columns past `main` by the portable dot.
///
/// # Safety
/// `L`'s features are available; each listed row is inside `m`, `x` has `cols` values, and
/// `main <= cols` is a multiple of `4 * L::LANES`.
#[inline(always)]
unsafe fn rows_at_once<L: Lanes, const N: usize>(
    m: &Matrix<'_, i8>,
    main: usize,
    first: usize,
    stride: usize,
    x: &[f32],
) -> [f32; N] {
    let (q, cols, w) = (m.data, m.cols, L::LANES);
    // SAFETY: rows and columns as the caller promised; prefetch addresses are built with
    // `wrapping_add` and never dereferenced. (Plain loops, no closures: a closure would not
    // inherit the entry point's `target_feature`s, and its intrinsics would not inline.)
    unsafe {
        let mut ptr = [q.as_ptr(); N];
        for (k, p) in ptr.iter_mut().enumerate() {
            *p = q.as_ptr().add((first + k * stride) * cols);
        }
        let xp = x.as_ptr();
        let mut acc = [[L::zero(); 2]; N];
        let mut c = 0;
        while c < main {
            let xv = [
                L::load(xp.add(c)),
                L::load(xp.add(c + w)),
                L::load(xp.add(c + 2 * w)),
                L::load(xp.add(c + 3 * w)),
            ];
            for k in 0..N {
                let p = ptr[k].add(c);
                _mm_prefetch(p.wrapping_add(PREFETCH), _MM_HINT_T0);
                acc[k][0] = L::fmadd(L::widen(p), xv[0], acc[k][0]);
                acc[k][1] = L::fmadd(L::widen(p.add(w)), xv[1], acc[k][1]);
                acc[k][0] = L::fmadd(L::widen(p.add(2 * w)), xv[2], acc[k][0]);
                acc[k][1] = L::fmadd(L::widen(p.add(3 * w)), xv[3], acc[k][1]);
            }
            c += 4 * w;
        }
        let mut sums = [0f32; N];
        for (k, s) in sums.iter_mut().enumerate() {
            let r = first + k * stride;
            let row = &q[r * cols + main..(r + 1) * cols];
            *s = L::reduce(acc[k][0], acc[k][1]) + dot_i8(row, &x[main..]);
        }
        sums
    }
}

/// The int8 GEMV at the width `L`.
pub(crate) struct I8<L>(PhantomData<L>);

/// Both widths' [`RowKernel`]: the entry points carry the width's `target_feature`.
macro_rules! row_kernel {
    ($lanes:ty, $features:literal) => {
        impl RowKernel<i8> for I8<$lanes> {
            const BLOCK: usize = 4 * <$lanes as Lanes>::LANES;
            const STREAMED: bool = true;
            type X<'x> = &'x [f32];

            unsafe fn with_x<R>(
                _: &Matrix<'_, i8>,
                x: &[f32],
                _: usize,
                f: impl FnOnce(&&[f32]) -> R,
            ) -> R {
                f(&x)
            }

            #[target_feature(enable = $features)]
            unsafe fn rows<const N: usize>(
                m: &Matrix<'_, i8>,
                main: usize,
                first: usize,
                stride: usize,
                x: &&[f32],
            ) -> [f32; N] {
                // SAFETY: the features are on (this function's own); the rest is the
                // caller's contract, which is `rows_at_once`'s.
                unsafe { rows_at_once::<$lanes, N>(m, main, first, stride, x) }
            }
        }
    };
}

row_kernel!(Avx2, "avx2,fma");
row_kernel!(Avx512, "avx512f");

/// The int8 GEMM tile on AVX2 + FMA: each group of eight weights of a row widened once and
/// used for all `V` vectors.
pub(crate) struct I8Avx2Tile;

impl TileKernel<i8> for I8Avx2Tile {
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn tile<const R: usize, const V: usize>(
        m: &Matrix<'_, i8>,
        r0: usize,
        x: &[f32],
        v0: usize,
    ) -> [[f32; V]; R] {
        let (q, cols) = (m.data, m.cols);
        let main = cols / 8 * 8;
        core::array::from_fn(|i| {
            let r = r0 + i;
            let mut acc = [_mm256_setzero_ps(); V];
            // SAFETY: row `r` is inside `q` and vectors v0..v0+V inside `x` (the caller's
            // contract); `c + 8 <= main <= cols`.
            unsafe {
                let (qp, xp) = (q.as_ptr().add(r * cols), x.as_ptr());
                let mut c = 0;
                while c < main {
                    let w = Avx2::widen(qp.add(c));
                    for (j, a) in acc.iter_mut().enumerate() {
                        *a = _mm256_fmadd_ps(w, _mm256_loadu_ps(xp.add((v0 + j) * cols + c)), *a);
                    }
                    c += 8;
                }
            }
            let row = &q[r * cols + main..(r + 1) * cols];
            core::array::from_fn(|j| {
                let v = v0 + j;
                hsum(acc[j]) + dot_i8(row, &x[v * cols + main..(v + 1) * cols])
            })
        })
    }
}
