//! The check of the int8q GEMVs, which quantise `x` (`table::INT8_Q15`: the Cortex-M ones,
//! `arm/int8.rs`, which only the core runs, and the AArch64 ones,
//! `aarch64/int8.rs`, which the host tests run under emulation): every runnable fast kernel of
//! the int8q table against the portable integer twin (`Int16Portable`), over seeded rows
//! that hit every path (four-row groups and leftover rows, columns past the main loop, more
//! than one 32-bit chunk, int8's extremes, the f32 fallback for a non-finite or over-long
//! `x`, an all-zero `x`). Integer sums are exact, so every output must be the twin's bits;
//! and the twin must stay within the quantisation bound of `int16_activations.rs` of the f32
//! portable kernel. The firmware's benchmark mode runs it and prints the counts; a hil test
//! asserts both zero.

use super::gemv::{gemv, portable_rows};
use super::int16_activations::{quantise, Int16Portable, QuantisedX};
use super::matrix::Matrix;
use super::table::{GemvFn, INT8_Q15};

/// What the check found.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Int8Check {
    /// GEMV kernels checked (the table's runnable integer kernels; their GEMMs with them).
    pub kernels: u32,
    /// Outputs compared, over all kernels.
    pub outputs: u32,
    /// Outputs whose bits differ from the portable integer twin's.
    pub mismatches: u32,
    /// Twin outputs farther from the f32 portable kernel's than the quantisation bound.
    pub beyond_bound: u32,
}

/// The shapes checked: rows, columns, the magnitude of `x` (NaN: one non-finite value).
const SHAPES: [(usize, usize, f32); 10] = [
    (4, 16, 1.0),
    (8, 1024, 1.0),
    (12, 1184, 2.0),
    (7, 77, 0.5),
    (5, 3, 1.0),
    (9, 1040, 1e-3),
    (3, 2050, 3e4),
    (4, 4100, 1.0),
    (6, 100, f32::NAN),
    (4, 64, 0.0),
];
const MAX_WEIGHTS: usize = 16400;
const MAX_X: usize = 4100;

/// Seeded xorshift32: the check must not depend on test-support (a dev-dependency).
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

/// The int8 kernels that quantise `x` against their portable twins (see the module docs). Uses
/// ~40 KiB of stack.
pub fn int8_kernel_check() -> Int8Check {
    let mut out = Int8Check::default();
    let mut rng = Xorshift(0x9E37_79B9);
    let mut w = [0i8; MAX_WEIGHTS];
    let mut x = [0f32; MAX_X];
    let mut scales = [0f32; 16];
    let mut bias = [0f32; 16];
    let (mut fast, mut twin, mut float) = ([0f32; 16], [0f32; 16], [0f32; 16]);
    let kernels = || INT8_Q15.fast.iter().filter(|k| k.target.available());
    out.kernels = kernels().count() as u32;
    for seed in 0..3 {
        for &(rows, cols, mag) in &SHAPES {
            let w = &mut w[..rows * cols];
            for v in w.iter_mut() {
                *v = match rng.next() % 8 {
                    0 => 127,
                    1 => -127,
                    2 if seed == 2 => -128,
                    _ => ((rng.next() % 255) as i32 - 127) as i8,
                };
            }
            let x = &mut x[..cols];
            for v in x.iter_mut() {
                *v = if mag.is_nan() { 1.0 } else { mag } * rng.signed();
            }
            if mag.is_nan() {
                x[cols / 2] = f32::NAN;
            }
            for (s, b) in scales.iter_mut().zip(bias.iter_mut()).take(rows) {
                *s = rng.signed().abs() * 1e-2;
                *b = rng.signed();
            }
            let m = Matrix::scaled(w, &scales[..rows], rows, cols);
            let (twin, float) = (&mut twin[..rows], &mut float[..rows]);
            let run = |k: GemvFn<i8>, y: &mut [f32]| {
                // SAFETY: `k`'s target is available (filtered above, or portable).
                unsafe { k(&m, x, &bias[..rows], y) }
            };
            run(gemv::<i8, Int16Portable>, twin);
            portable_rows(&m, x, &bias[..rows], float);
            for k in kernels() {
                let fast = &mut fast[..rows];
                run(k.run.gemv, fast);
                for (f, t) in fast.iter().zip(twin.iter()) {
                    out.outputs += 1;
                    out.mismatches += u32::from(f.to_bits() != t.to_bits());
                }
            }
            out.beyond_bound += beyond_bound(&m, x, &bias[..rows], twin, float);
        }
    }
    // The GEMM (one GEMV per vector): three vectors of 77 columns, each the twin's GEMV.
    let (rows, cols, n) = (6, 77, 3);
    let m = Matrix::scaled(&w[..rows * cols], &scales[..rows], rows, cols);
    for k in kernels() {
        let Some(gemm) = k.run.gemm else { continue };
        let mut y = [0f32; 3 * 6];
        // SAFETY: `k`'s target is available (filtered above).
        unsafe { gemm(&m, &x[..n * cols], n, &bias[..rows], &mut y, rows) };
        for v in 0..n {
            // SAFETY: the portable twin runs anywhere.
            unsafe { gemv::<i8, Int16Portable>(&m, &x[v * cols..], &bias[..rows], &mut twin) };
            for (f, t) in y[v * rows..(v + 1) * rows].iter().zip(&twin[..rows]) {
                out.outputs += 1;
                out.mismatches += u32::from(f.to_bits() != t.to_bits());
            }
        }
    }
    out
}

/// Rows where the twin `t` and the f32 kernel `f` differ by more than the quantisation bound:
/// `|scale| (0.51 s sum |w| + 2 (n + 4) u (sum |w x| + s sum |w|)) + 4 u (|f| + |bias|)`.
fn beyond_bound(m: &Matrix<'_, i8>, x: &[f32], bias: &[f32], t: &[f32], f: &[f32]) -> u32 {
    let mut q = QuantisedX::new();
    let Some(s) = quantise(x, &mut q.0) else {
        // Not quantised: the twin ran the f32 products, the very same bits.
        return t
            .iter()
            .zip(f)
            .filter(|(a, b)| a.to_bits() != b.to_bits())
            .count() as u32;
    };
    let u = f32::EPSILON / 2.0;
    let n = m.cols as f32;
    let mut bad = 0;
    for r in 0..m.rows {
        let row = m.row(r);
        let sum_w: f32 = row.iter().map(|v| f32::from(*v).abs()).sum();
        let sum_wx: f32 = row
            .iter()
            .zip(x)
            .map(|(a, b)| (f32::from(*a) * b).abs())
            .sum();
        let bound = m.scales[r].abs()
            * (0.51 * s * sum_w + 2.0 * (n + 4.0) * u * (sum_wx + s * sum_w))
            + 4.0 * u * (f[r].abs() + bias[r].abs());
        let within = (t[r] - f[r]).abs() <= bound;
        bad += u32::from(!within);
    }
    bad
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::Target;

    #[test]
    fn the_integer_kernels_are_their_twins_bits_and_the_twin_within_its_bound() {
        // On x86 the AVX2 one (vpmaddwd) runs here where the CPU has AVX2, on AArch64 the
        // NEON ones (SMLAL, and SDOT where the core has it); the Cortex-M ones in the
        // firmware's benchmark. And the twin against the f32 products, the bound the kernels
        // are held to.
        let c = int8_kernel_check();
        let runnable = crate::kernels::table::gemvs_in(&INT8_Q15);
        let integer = runnable.iter().filter(|k| k.0 != Target::Portable).count() as u32;
        assert_eq!(c.kernels, integer);
        assert_eq!(c.mismatches, 0, "{c:?}");
        assert_eq!(c.outputs > 0, integer > 0, "{c:?}");
        assert_eq!(c.beyond_bound, 0);
        std::println!(
            "{integer} integer int8 kernels, {} outputs checked",
            c.outputs
        );
    }

    #[cfg(all(target_arch = "x86_64", feature = "std"))]
    #[test]
    fn an_avx2_host_runs_its_integer_int8q_kernel() {
        let avx2 = Target::Avx2.available();
        assert_eq!(int8_kernel_check().kernels, u32::from(avx2));
    }

    #[cfg(all(target_arch = "aarch64", feature = "std"))]
    #[test]
    fn every_aarch64_core_runs_an_integer_int8_kernel() {
        // SMLAL is baseline, so the check above never checks nothing on AArch64.
        assert!(int8_kernel_check().kernels >= 1);
    }
}
