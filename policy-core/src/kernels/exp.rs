//! A vectorised `exp` (and the sigmoid and tanh built on it), with its portable scalar twin.
//!
//! Cephes' `expf`: `x = n ln 2 + r` with a two-part `ln 2` (Cody-Waite), a degree-6
//! polynomial for `e^r` on `|r| <= ln 2 / 2`, and `2^n` built in the exponent bits. Within
//! 2 ulp of the correctly rounded value over the normal range. Below `ln(2^-126)` the result is
//! 0 (no subnormals: a softmax weight that small is 0 next to the largest, which is 1); from
//! `127.5 ln 2` (88.38, a little before f32 overflows at 88.72) it is infinity; NaN stays NaN.
//!
//! `tanh` uses `1 - 2 / (e^{2|x|} + 1)` with the sign restored, and below `|x| < 1/8`, where
//! that form cancels, its Taylor series to `x^9` (truncation below 1e-11 relative).

/// Inputs below this give 0; `ln(2^-126)`.
pub(crate) const EXP_LO: f32 = -87.336_55;
/// Inputs above this give infinity: `127.5 ln 2`, so that `2^n` stays a normal f32.
pub(crate) const EXP_HI: f32 = 88.376_26;
pub(crate) const LOG2E: f32 = core::f32::consts::LOG2_E;
pub(crate) const LN2_HI: f32 = 0.693_359_4;
pub(crate) const LN2_LO: f32 = -2.121_944_4e-4;
/// Coefficients of `e^r ~ 1 + r + r^2 (P0 r^5 + ... + P5)`.
pub(crate) const P: [f32; 6] = [
    1.987_569_1e-4,
    1.398_2e-3,
    8.333_452e-3,
    4.166_579_6e-2,
    1.666_666_5e-1,
    0.5,
];
/// Below this `|x|`, tanh is its Taylor series.
pub(crate) const TANH_SMALL: f32 = 0.125;
/// Taylor coefficients of tanh: x - x^3/3 + 2x^5/15 - 17x^7/315 + 62x^9/2835.
pub(crate) const TANH_T: [f32; 4] = [-1.0 / 3.0, 2.0 / 15.0, -17.0 / 315.0, 62.0 / 2835.0];

/// The scalar twin of the vector `exp`, operation for operation (without fused multiply-adds).
pub fn exp(x: f32) -> f32 {
    if x.is_nan() {
        return x;
    }
    if x < EXP_LO {
        return 0.0;
    }
    if x > EXP_HI {
        return f32::INFINITY;
    }
    let n = round(x * LOG2E);
    let r = x - n * LN2_HI - n * LN2_LO;
    let mut p = P[0];
    for c in &P[1..] {
        p = p * r + *c;
    }
    let p = p * (r * r) + r + 1.0;
    // n is in [-126, 127], so 2^n is a normal f32.
    p * f32::from_bits(((n as i32 + 127) as u32) << 23)
}

/// `floor(y + 0.5)`, as the vector code rounds (`|y| <= 128`).
fn round(y: f32) -> f32 {
    let t = y + 0.5;
    let i = t as i32 as f32;
    if i > t {
        i - 1.0
    } else {
        i
    }
}

/// `1 / (1 + e^-x)`.
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

pub fn tanh(x: f32) -> f32 {
    let a = x.abs();
    if a < TANH_SMALL {
        let z = x * x;
        let p = ((TANH_T[3] * z + TANH_T[2]) * z + TANH_T[1]) * z + TANH_T[0];
        return x + x * z * p;
    }
    let t = 1.0 - 2.0 / (exp(2.0 * a) + 1.0);
    if x < 0.0 {
        -t
    } else {
        t
    }
}

/// `v[i] = exp(v[i] - shift)`; returns the sum of the results (the portable twin; the
/// model calls the table's choice, `kernels::exp_shifted`).
pub fn exp_shifted(v: &mut [f32], shift: f32) -> f32 {
    let mut sum = 0.0;
    for x in v.iter_mut() {
        *x = exp(*x - shift);
        sum += *x;
    }
    sum
}

pub fn sigmoid_in_place(v: &mut [f32]) {
    v.iter_mut().for_each(|x| *x = sigmoid(*x));
}

pub fn tanh_in_place(v: &mut [f32]) {
    v.iter_mut().for_each(|x| *x = tanh(*x));
}

#[cfg(target_arch = "x86_64")]
pub(crate) mod avx2 {
    //! The same operations, eight lanes at a time; tails go through the scalar twin.
    use core::arch::x86_64::*;

    use super::*;

    /// `exp` of eight lanes.
    ///
    /// # Safety
    /// AVX2 and FMA are available.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn exp8(x: __m256) -> __m256 {
        let lo = _mm256_set1_ps(EXP_LO);
        let hi = _mm256_set1_ps(EXP_HI);
        // max/min return their second operand when one is NaN: NaN passes through.
        let xc = _mm256_min_ps(hi, _mm256_max_ps(lo, x));
        let n = _mm256_floor_ps(_mm256_fmadd_ps(
            xc,
            _mm256_set1_ps(LOG2E),
            _mm256_set1_ps(0.5),
        ));
        let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(LN2_HI), xc);
        let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(LN2_LO), r);
        let mut p = _mm256_set1_ps(P[0]);
        for c in &P[1..] {
            p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(*c));
        }
        let p = _mm256_fmadd_ps(
            p,
            _mm256_mul_ps(r, r),
            _mm256_add_ps(r, _mm256_set1_ps(1.0)),
        );
        let bits = _mm256_slli_epi32(
            _mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127)),
            23,
        );
        let y = _mm256_mul_ps(p, _mm256_castsi256_ps(bits));
        // Outside [lo, hi]: 0 below, infinity above (comparisons are false for NaN).
        let under = _mm256_cmp_ps(x, lo, _CMP_LT_OQ);
        let over = _mm256_cmp_ps(x, hi, _CMP_GT_OQ);
        let y = _mm256_andnot_ps(under, y);
        _mm256_blendv_ps(y, _mm256_set1_ps(f32::INFINITY), over)
    }

    /// [`super::exp_shifted`], eight values at a time.
    ///
    /// # Safety
    /// AVX2 and FMA are available.
    #[target_feature(enable = "avx2,fma")]
    pub(crate) unsafe fn exp_shifted(v: &mut [f32], shift: f32) -> f32 {
        let n = v.len();
        let p = v.as_mut_ptr();
        let s = _mm256_set1_ps(shift);
        let mut acc = _mm256_setzero_ps();
        let mut i = 0;
        // SAFETY: every access is at an offset below `n = v.len()`.
        unsafe {
            while i + 8 <= n {
                let y = exp8(_mm256_sub_ps(_mm256_loadu_ps(p.add(i)), s));
                _mm256_storeu_ps(p.add(i), y);
                acc = _mm256_add_ps(acc, y);
                i += 8;
            }
        }
        let mut lanes = [0f32; 8];
        // SAFETY: `lanes` has room for eight floats.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), acc) };
        let mut sum = lanes.iter().sum::<f32>();
        lanewise(&mut v[i..], |x| exp8(_mm256_sub_ps(x, s)));
        for x in &v[i..] {
            sum += *x;
        }
        sum
    }

    /// `f` on a tail shorter than eight, through a padded copy: every value goes through the
    /// same vector code, so none depends on where in a slice it sits.
    ///
    /// # Safety
    /// AVX2 and FMA are available.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn lanewise(tail: &mut [f32], f: impl Fn(__m256) -> __m256) {
        let mut lanes = [0f32; 8];
        let n = tail.len().min(8);
        lanes[..n].copy_from_slice(&tail[..n]);
        // SAFETY: `lanes` has room for eight floats.
        let y = f(unsafe { _mm256_loadu_ps(lanes.as_ptr()) });
        // SAFETY: as above.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), y) };
        tail[..n].copy_from_slice(&lanes[..n]);
    }

    /// [`super::sigmoid_in_place`], eight values at a time.
    ///
    /// # Safety
    /// AVX2 and FMA are available.
    #[target_feature(enable = "avx2,fma")]
    pub(crate) unsafe fn sigmoid_in_place(v: &mut [f32]) {
        let n = v.len();
        let p = v.as_mut_ptr();
        let mut i = 0;
        // SAFETY: every access is at an offset below `n = v.len()`.
        unsafe {
            while i + 8 <= n {
                _mm256_storeu_ps(p.add(i), sigmoid8(_mm256_loadu_ps(p.add(i))));
                i += 8;
            }
        }
        lanewise(&mut v[i..], |x| sigmoid8(x));
    }

    /// `sigmoid` of eight lanes.
    ///
    /// # Safety
    /// AVX2 and FMA are available.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn sigmoid8(x: __m256) -> __m256 {
        let one = _mm256_set1_ps(1.0);
        let e = exp8(_mm256_sub_ps(_mm256_setzero_ps(), x));
        _mm256_div_ps(one, _mm256_add_ps(one, e))
    }

    /// [`super::tanh_in_place`], eight values at a time.
    ///
    /// # Safety
    /// AVX2 and FMA are available.
    #[target_feature(enable = "avx2,fma")]
    pub(crate) unsafe fn tanh_in_place(v: &mut [f32]) {
        let n = v.len();
        let p = v.as_mut_ptr();
        let mut i = 0;
        // SAFETY: every access is at an offset below `n = v.len()`.
        unsafe {
            while i + 8 <= n {
                _mm256_storeu_ps(p.add(i), tanh8(_mm256_loadu_ps(p.add(i))));
                i += 8;
            }
        }
        lanewise(&mut v[i..], |x| tanh8(x));
    }

    /// `tanh` of eight lanes.
    ///
    /// # Safety
    /// AVX2 and FMA are available.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    fn tanh8(x: __m256) -> __m256 {
        let one = _mm256_set1_ps(1.0);
        let two = _mm256_set1_ps(2.0);
        let sign = _mm256_set1_ps(-0.0);
        let a = _mm256_andnot_ps(sign, x);
        let e = exp8(_mm256_mul_ps(two, a));
        let t = _mm256_sub_ps(one, _mm256_div_ps(two, _mm256_add_ps(e, one)));
        let big = _mm256_or_ps(t, _mm256_and_ps(sign, x));
        let z = _mm256_mul_ps(x, x);
        let mut q = _mm256_set1_ps(TANH_T[3]);
        for c in TANH_T[..3].iter().rev() {
            q = _mm256_fmadd_ps(q, z, _mm256_set1_ps(*c));
        }
        let tiny = _mm256_fmadd_ps(_mm256_mul_ps(x, z), q, x);
        let use_tiny = _mm256_cmp_ps(a, _mm256_set1_ps(TANH_SMALL), _CMP_LT_OQ);
        _mm256_blendv_ps(big, tiny, use_tiny)
    }
}
