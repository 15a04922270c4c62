//! The check of the attention's float kernels (`table::SCORES`, `POOL`, `EXP_SHIFTED`, and,
//! exact, `COPY_F32`, which gathers CAP's blocks, and `ALL_FINITE`, each token's check; and the
//! GRU's `SIGMOID` and `TANH`, on the same `exp`): every
//! runnable fast kernel (Helium's on the Cortex-M55, `arm/attention.rs`, which only the core
//! runs; AVX2's on an x86 host) over seeded shapes that hit every path (2 x 2 tiles and the
//! leftover rows and tokens, columns past the last four and sixteen, blocks with and without a
//! rescale, `exp`'s clamps and specials). Float kernels reassociate and fuse, so they are held to
//! bounds, not to the twin's bits:
//!
//! - a score within `2 k eps sum |a b|` of the exact (f64) dot product, as the portable twin is;
//! - a pooled element within `2 (nt + 1) eps m` of the exact recurrence (`m` the same recurrence
//!   over the terms' magnitudes);
//! - an `exp` within 4 ulp of the scalar twin's (each within 2 ulp of the correctly rounded
//!   value), or both below the smallest normal f32 (Helium flushes a subnormal result to zero,
//!   where the twin, at exactly `EXP_LO`, gives one); the specials (0 below the range,
//!   infinity above, NaN) the twin's; the returned sum within `(n + 4) eps sum`.
//!
//! And where the model relies on bits, bits: a score, a pooled row and an `exp` must not depend
//! on the blocking (a token scored or pooled alone, a value exponentiated alone, give the same
//! bits as in the block). The firmware's benchmark runs it on the core and prints the counts; a
//! hil test asserts them zero.

use super::exp;
use super::table::{ALL_FINITE, COPY_F32, EXP_SHIFTED, POOL, SCORES, SIGMOID, TANH};

/// What the check found.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct AttentionCheck {
    /// Fast kernels checked (scores, pooling and `exp` together).
    pub kernels: u32,
    /// Outputs compared, over all kernels.
    pub outputs: u32,
    /// Outputs outside their bound.
    pub beyond_bound: u32,
    /// Outputs whose bits change with the blocking.
    pub blocking_mismatches: u32,
    /// The largest `exp` difference from the scalar twin, in ulp.
    pub exp_max_ulp: u32,
}

/// Scores: rows, tokens, columns.
const SCORE_SHAPES: [(usize, usize, usize); 7] = [
    (16, 4, 260),
    (5, 3, 77),
    (2, 8, 4),
    (3, 1, 3),
    (1, 5, 17),
    (4, 4, 130),
    (7, 6, 64),
];
/// Pooling: columns, tokens, whether a rescale is in the block.
const POOL_SHAPES: [(usize, usize, bool); 7] = [
    (260, 8, false),
    (260, 4, true),
    (77, 7, false),
    (3, 5, true),
    (16, 4, false),
    (35, 9, false),
    (64, 1, true),
];
const MAX_A: usize = 16 * 260;
const MAX_B: usize = 9 * 260;
const MAX_K: usize = 260;

/// Seeded xorshift32 (no dev-dependency in the check the core runs).
struct Xorshift(u32);

impl Xorshift {
    fn next(&mut self) -> u32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 17;
        self.0 ^= self.0 << 5;
        self.0
    }

    /// Uniform in [-1, 1).
    fn signed(&mut self) -> f32 {
        (self.next() >> 8) as f32 / (1u32 << 23) as f32 - 1.0
    }
}

/// The attention kernels against their bounds and the blocking (see the module docs). Uses
/// ~30 KiB of stack.
pub fn attention_kernel_check() -> AttentionCheck {
    let mut out = AttentionCheck::default();
    let mut rng = Xorshift(0x2545_F491);
    let mut a = [0f32; MAX_A];
    let mut b = [0f32; MAX_B];
    check_scores(&mut out, &mut rng, &mut a, &mut b);
    check_pool(&mut out, &mut rng, &mut b);
    check_exp(&mut out, &mut rng);
    check_copy(&mut out, &mut rng, &mut a, &mut b);
    check_finite(&mut out, &mut rng, &mut a);
    check_gates(&mut out, &mut rng);
    out
}

/// The GRU's sigmoid within 8 ulp of the scalar twin's (the `exp`'s 4 through `1 / (1 + e)`),
/// or both below the smallest normal; its tanh within `4 eps` of the twin's (absolute:
/// `1 - 2 / (e + 1)` cancels near its Taylor range, and `|tanh| <= 1`); NaN for NaN.
fn check_gates(out: &mut AttentionCheck, rng: &mut Xorshift) {
    let sig = || SIGMOID.fast.iter().filter(|k| k.target.available());
    let tanh = || TANH.fast.iter().filter(|k| k.target.available());
    out.kernels += (sig().count() + tanh().count()) as u32;
    const N: usize = 67;
    for round in 0..3 {
        let mut x = [0f32; N];
        for (i, v) in x.iter_mut().enumerate() {
            *v = match (round, i) {
                (0, 0) => f32::NAN,
                (0, 1) => 100.0,
                (0, 2) => -100.0,
                (0, 3) => exp::TANH_SMALL,
                (0, 4) => -exp::TANH_SMALL,
                (0, 5) => 0.0,
                (1, _) => 0.2 * rng.signed(),
                _ => 12.0 * rng.signed(),
            };
        }
        for kernel in sig() {
            let mut v = x;
            // SAFETY: the kernel's target is available (filtered above).
            unsafe { (kernel.run)(&mut v) };
            for (x, got) in x.iter().zip(v) {
                let twin = exp::sigmoid(*x);
                let tiny = |v: f32| v.abs() < f32::MIN_POSITIVE;
                let ok = (twin.is_nan() && got.is_nan())
                    || (tiny(twin) && tiny(got))
                    || ulps(got, twin) <= 8;
                out.outputs += 1;
                out.beyond_bound += u32::from(!ok);
            }
        }
        for kernel in tanh() {
            let mut v = x;
            // SAFETY: the kernel's target is available (filtered above).
            unsafe { (kernel.run)(&mut v) };
            for (x, got) in x.iter().zip(v) {
                let twin = exp::tanh(*x);
                let ok = (twin.is_nan() && got.is_nan())
                    || within(
                        f64::from(got),
                        f64::from(twin),
                        4.0 * f64::from(f32::EPSILON),
                    );
                out.outputs += 1;
                out.beyond_bound += u32::from(!ok);
            }
        }
    }
}

/// The finite check (each token's, on its way in) is the portable one's answer, whatever the
/// length and wherever the one non-finite value sits (counted under `beyond_bound`, a bound of
/// 0).
fn check_finite(out: &mut AttentionCheck, rng: &mut Xorshift, a: &mut [f32]) {
    let fast = || ALL_FINITE.fast.iter().filter(|k| k.target.available());
    out.kernels += fast().count() as u32;
    let bad = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -f32::NAN];
    for n in [0usize, 1, 7, 8, 9, 16, 77, 768] {
        for at in [None, Some(0), Some(n / 2), Some(n.saturating_sub(1))] {
            let v = &mut a[..n];
            v.iter_mut().for_each(|x| *x = f32::MAX * rng.signed());
            if let (Some(i), true) = (at, n > 0) {
                v[i] = bad[rng.next() as usize % bad.len()];
            }
            let twin = super::portable::all_finite(v);
            for kernel in fast() {
                // SAFETY: the kernel's target is available (filtered above).
                let got = unsafe { (kernel.run)(v) };
                out.outputs += 1;
                out.beyond_bound += u32::from(got != twin);
            }
        }
    }
}

/// A copy is exact: every value's bits, NaN payloads and signed zeros included, and nothing
/// past the common length (counted under `beyond_bound`, a bound of 0).
fn check_copy(out: &mut AttentionCheck, rng: &mut Xorshift, a: &mut [f32], b: &mut [f32]) {
    let fast = || COPY_F32.fast.iter().filter(|k| k.target.available());
    out.kernels += fast().count() as u32;
    for n in [0, 1, 15, 16, 17, 77, 768, 1000] {
        a[..n]
            .iter_mut()
            .for_each(|v| *v = f32::from_bits(rng.next()));
        for kernel in fast() {
            b[..n + 1].fill(7.0);
            // SAFETY: the kernel's target is available (filtered above).
            unsafe { (kernel.run)(&mut b[..n], &a[..n]) };
            for (x, y) in a[..n].iter().zip(&b[..n]) {
                out.outputs += 1;
                out.beyond_bound += u32::from(x.to_bits() != y.to_bits());
            }
            out.beyond_bound += u32::from(b[n] != 7.0);
        }
    }
}

fn check_scores(out: &mut AttentionCheck, rng: &mut Xorshift, a: &mut [f32], b: &mut [f32]) {
    let fast = || SCORES.fast.iter().filter(|k| k.target.available());
    out.kernels += fast().count() as u32;
    for &(m, n, k) in &SCORE_SHAPES {
        let (a, b) = (&mut a[..m * k], &mut b[..n * k]);
        a.iter_mut().for_each(|v| *v = 3.0 * rng.signed());
        b.iter_mut().for_each(|v| *v = 3.0 * rng.signed());
        for kernel in fast() {
            let mut s = [0f32; 64];
            let mut one = [0f32; 16];
            // SAFETY: the kernel's target is available (filtered above).
            unsafe { (kernel.run)(a, b, k, &mut s[..m * n]) };
            for j in 0..n {
                // SAFETY: as above.
                unsafe { (kernel.run)(a, &b[j * k..(j + 1) * k], k, &mut one[..m]) };
                for i in 0..m {
                    let (ai, bj) = (&a[i * k..(i + 1) * k], &b[j * k..(j + 1) * k]);
                    let (exact, mag) = ai.iter().zip(bj).fold((0f64, 0f64), |(e, g), (x, y)| {
                        let p = f64::from(*x) * f64::from(*y);
                        (e + p, g + p.abs())
                    });
                    let bound = 2.0 * k as f64 * f64::from(f32::EPSILON) * mag + 1e-30;
                    let got = s[i * n + j];
                    out.outputs += 1;
                    out.beyond_bound += u32::from(!within(f64::from(got), exact, bound));
                    out.blocking_mismatches += u32::from(one[i].to_bits() != got.to_bits());
                }
            }
        }
    }
}

fn check_pool(out: &mut AttentionCheck, rng: &mut Xorshift, b: &mut [f32]) {
    let fast = || POOL.fast.iter().filter(|k| k.target.available());
    out.kernels += fast().count() as u32;
    for &(k, nt, rescale) in &POOL_SHAPES {
        let b = &mut b[..nt * k];
        b.iter_mut().for_each(|v| *v = 3.0 * rng.signed());
        let (mut s, mut w) = ([1f32; 9], [0f32; 9]);
        for t in 0..nt {
            w[t] = rng.signed().abs();
            if rescale && t % 2 == 0 {
                s[t] = rng.signed().abs();
            }
        }
        let mut g0 = [0f32; MAX_K];
        g0[..k].iter_mut().for_each(|v| *v = rng.signed());
        for kernel in fast() {
            let (mut whole, mut steps) = (g0, g0);
            // SAFETY: the kernel's target is available (filtered above).
            unsafe { (kernel.run)(&mut whole[..k], &s[..nt], &w[..nt], b) };
            for t in 0..nt {
                let tok = &b[t * k..(t + 1) * k];
                // SAFETY: as above.
                unsafe { (kernel.run)(&mut steps[..k], &s[t..t + 1], &w[t..t + 1], tok) };
            }
            for c in 0..k {
                let (mut exact, mut mag) = (f64::from(g0[c]), f64::from(g0[c].abs()));
                for t in 0..nt {
                    let p = f64::from(w[t]) * f64::from(b[t * k + c]);
                    exact = f64::from(s[t]) * exact + p;
                    mag = f64::from(s[t]) * mag + p.abs();
                }
                let bound = 2.0 * (nt + 1) as f64 * f64::from(f32::EPSILON) * mag + 1e-30;
                out.outputs += 1;
                out.beyond_bound += u32::from(!within(f64::from(whole[c]), exact, bound));
                out.blocking_mismatches += u32::from(whole[c].to_bits() != steps[c].to_bits());
            }
        }
    }
}

/// `|got - exact| <= bound`, false for NaN (a NaN output is outside every bound).
fn within(got: f64, exact: f64, bound: f64) -> bool {
    matches!(
        (got - exact).abs().partial_cmp(&bound),
        Some(core::cmp::Ordering::Less | core::cmp::Ordering::Equal)
    )
}

/// The distance in ulp between two finite f32 of one sign (`u32::MAX` otherwise).
fn ulps(x: f32, y: f32) -> u32 {
    if x == y {
        return 0;
    }
    if !(x.is_finite() && y.is_finite()) || (x < 0.0) != (y < 0.0) {
        return u32::MAX;
    }
    x.to_bits().abs_diff(y.to_bits())
}

fn check_exp(out: &mut AttentionCheck, rng: &mut Xorshift) {
    let fast = || EXP_SHIFTED.fast.iter().filter(|k| k.target.available());
    out.kernels += fast().count() as u32;
    const N: usize = 67;
    let mut x = [0f32; N];
    let specials = [
        f32::NAN,
        f32::INFINITY,
        f32::NEG_INFINITY,
        0.0,
        -0.0,
        exp::EXP_LO,
        exp::EXP_LO - 1e-3,
        exp::EXP_HI,
        exp::EXP_HI + 1e-3,
        -87.0,
        88.0,
    ];
    for round in 0..4 {
        for (i, v) in x.iter_mut().enumerate() {
            *v = match specials.get(i) {
                Some(s) if round == 0 => *s,
                // The softmax's range, then the whole one.
                _ if round < 3 => 20.0 * rng.signed(),
                _ => 90.0 * rng.signed(),
            };
        }
        let shift = if round == 2 { 1.5 } else { 0.0 };
        for kernel in fast() {
            let mut v = x;
            // SAFETY: the kernel's target is available (filtered above).
            let sum = unsafe { (kernel.run)(&mut v, shift) };
            let mut twin_sum = 0f32;
            for (i, got) in v.iter().enumerate() {
                let twin = exp::exp(x[i] - shift);
                twin_sum += twin;
                let mut alone = [x[i]];
                // SAFETY: as above.
                unsafe { (kernel.run)(&mut alone, shift) };
                out.outputs += 1;
                out.blocking_mismatches += u32::from(alone[0].to_bits() != got.to_bits());
                let same_special = twin.is_nan() && got.is_nan();
                let d = if same_special { 0 } else { ulps(*got, twin) };
                // Helium flushes subnormal results to zero (the twin gives one at `EXP_LO`).
                let tiny = |v: f32| v.abs() < f32::MIN_POSITIVE;
                let d = if tiny(*got) && tiny(twin) { 0 } else { d };
                out.exp_max_ulp = out.exp_max_ulp.max(d);
                out.beyond_bound += u32::from(d > 4);
            }
            let tol = (N + 4) as f32 * f32::EPSILON * twin_sum.abs();
            let sums_agree = sum == twin_sum
                || (sum - twin_sum).abs() <= tol
                || (sum.is_nan() && twin_sum.is_nan());
            out.outputs += 1;
            out.beyond_bound += u32::from(!sums_agree);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_attention_kernels_are_within_their_bounds_and_do_not_depend_on_the_blocking() {
        // On x86 the AVX2 kernels run here where the CPU has them; Helium's in the firmware's
        // benchmark (hil.rs asserts the same counts zero there).
        let c = attention_kernel_check();
        let fast = |n: usize| n as u32;
        let runnable = fast(SCORES.runnable().len() - 1)
            + fast(POOL.runnable().len() - 1)
            + fast(EXP_SHIFTED.runnable().len() - 1)
            + fast(COPY_F32.runnable().len() - 1)
            + fast(ALL_FINITE.runnable().len() - 1)
            + fast(SIGMOID.runnable().len() - 1)
            + fast(TANH.runnable().len() - 1);
        assert_eq!(c.kernels, runnable, "{c:?}");
        assert_eq!(c.beyond_bound, 0, "{c:?}");
        assert_eq!(c.blocking_mismatches, 0, "{c:?}");
        assert_eq!(c.outputs > 0, runnable > 0, "{c:?}");
        assert!(c.exp_max_ulp <= 4, "{c:?}");
    }
}
