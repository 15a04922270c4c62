//! Int8-weight GEMV for x86-64 with AVX-512F, used where the CPU has it (detected at run
//! time): the twin of `int8_x86::gemv_i8` at twice the width. Measured on the paper CAP K=4
//! agent's matrices (a 2-core Xeon with AVX-512), the AVX2 form stays ~1.3-1.6x above reading
//! the int8 bytes once while this one comes within ~1.05-1.4x: sign-extending sixteen bytes
//! per `vpmovsxbd` halves the widening work per weight. The f16 GEMV gains nothing from the
//! width there (it is bound by the bytes), so it has no AVX-512 form.
//!
//! Each group of sixteen weights is widened exactly to f32 and FMA'd against f32
//! activations: the products are the portable kernel's, only the association of the sum
//! differs. The row scale multiplies the finished sum, as in the portable kernel.

use core::arch::x86_64::*;

use super::detected::Detected;
use super::int8_portable::{self, finish};
use super::int8_rows::{self, Rows, STREAMS};

static DETECTED: Detected = Detected::new();

/// Whether this CPU runs the AVX-512F kernel.
pub fn available() -> bool {
    DETECTED.get(detect)
}

#[cfg(feature = "std")]
fn detect() -> bool {
    std::is_x86_feature_detected!("avx512f")
}

#[cfg(not(feature = "std"))]
fn detect() -> bool {
    cfg!(target_feature = "avx512f")
}

#[cfg(feature = "std")]
extern crate std;

/// Columns per iteration: four groups of sixteen, two accumulators per row.
const BLOCK: usize = 64;
/// Prefetch distance in bytes ahead of each row stream.
const PREFETCH: usize = 512;

/// Sixteen int8 weights at `q`, exactly as f32.
///
/// # Safety
/// AVX-512F is available and 16 bytes at `q` are readable.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn widen16(q: *const i8) -> __m512 {
    // SAFETY: the caller's contract.
    unsafe { _mm512_cvtepi32_ps(_mm512_cvtepi8_epi32(_mm_loadu_si128(q as *const __m128i))) }
}

/// The dot products of `N` rows (`first + k * stride`) with `x`, scaled and biased into `y`.
///
/// # Safety
/// AVX-512F is available; each listed row is inside `q` (rows of `cols`) and `y`, and `x` has
/// `cols` values; `main <= cols` is a multiple of 64.
#[allow(clippy::too_many_arguments)]
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn rows_at_once<const N: usize>(
    q: &[i8],
    scales: &[f32],
    cols: usize,
    main: usize,
    first: usize,
    stride: usize,
    x: &[f32],
    bias: &[f32],
    y: &mut [f32],
) {
    // SAFETY: rows and columns as the caller promised; prefetch addresses are built with
    // `wrapping_add` and never dereferenced.
    unsafe {
        let ptr: [*const i8; N] =
            core::array::from_fn(|k| q.as_ptr().add((first + k * stride) * cols));
        let xp = x.as_ptr();
        let mut acc = [[_mm512_setzero_ps(); 2]; N];
        let mut c = 0;
        while c < main {
            let xv: [__m512; 4] = core::array::from_fn(|k| _mm512_loadu_ps(xp.add(c + 16 * k)));
            for k in 0..N {
                let p = ptr[k].add(c);
                _mm_prefetch(p.wrapping_add(PREFETCH), _MM_HINT_T0);
                acc[k][0] = _mm512_fmadd_ps(widen16(p), xv[0], acc[k][0]);
                acc[k][1] = _mm512_fmadd_ps(widen16(p.add(16)), xv[1], acc[k][1]);
                acc[k][0] = _mm512_fmadd_ps(widen16(p.add(32)), xv[2], acc[k][0]);
                acc[k][1] = _mm512_fmadd_ps(widen16(p.add(48)), xv[3], acc[k][1]);
            }
            c += BLOCK;
        }
        for (k, a) in acc.iter().enumerate() {
            let r = first + k * stride;
            let row = &q[r * cols + main..(r + 1) * cols];
            let sum = _mm512_reduce_add_ps(_mm512_add_ps(a[0], a[1]))
                + int8_portable::dot_i8(row, &x[main..]);
            y[r] = finish(sum, r, scales, bias);
        }
    }
}

/// [`int8_portable::gemv_i8`], falling back to it where the shapes do not fit the slices.
///
/// # Safety
/// AVX-512F is available.
#[target_feature(enable = "avx512f")]
pub(super) unsafe fn gemv_i8(
    q: &[i8],
    scales: &[f32],
    rows: usize,
    cols: usize,
    x: &[f32],
    bias: &[f32],
    y: &mut [f32],
) {
    let (streams, single): (Rows, Rows) = (rows_at_once::<STREAMS>, rows_at_once::<1>);
    // SAFETY: the features are there (our contract); `int8_rows::gemv` checks the shapes
    // that `rows_at_once` relies on.
    unsafe { int8_rows::gemv(q, scales, rows, cols, x, bias, y, BLOCK, streams, single) }
}
