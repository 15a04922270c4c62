//! Every kernel of every table this machine can run (not only the one dispatched to: the
//! table prefers AVX-512 where present, which would leave AVX2 untested) against the portable
//! twin, over sizes that hit every tail: columns not a multiple of 8, 16 or 32, rows not a
//! multiple of 4, and inputs large enough to take the fallbacks.
//!
//! These tests always build policy-core with `std` (test-support enables it), so the x86
//! kernels are detected at run time; a no_std build uses them only when compiled with the
//! target features.
//!
//! Tolerances: both paths form every product `w * x` exactly (f16 -> f32 is exact and FMA
//! does not round the product; the portable path rounds it once), and differ only in how the
//! sum is associated. Recursive summation of n terms errs by at most `n * u * sum |terms|`
//! (u = 2^-24) per path, so two paths differ by at most `2 n u sum |w x|` (plus the rounding
//! of each product, covered by the same bound).

use std::vec::Vec;
use std::{println, vec};

use half::f16;

use super::gemv::{gemv, portable_rows};
use super::matrix::{Matrix, Weight};
use super::table::{self, GemmFn, GemvFn, Tables};
use super::{portable, Target};
use crate::kernels;
use test_support::Rng;

/// Runs a GEMV kernel the table listed as runnable here.
#[allow(clippy::too_many_arguments)]
fn run_gemv<W: Weight>(
    k: GemvFn<W>,
    w: &[W],
    scales: &[f32],
    rows: usize,
    cols: usize,
    x: &[f32],
    bias: &[f32],
    y: &mut [f32],
) {
    // SAFETY: `Table::runnable` lists only kernels whose target this machine has.
    unsafe { k(&Matrix::scaled(w, scales, rows, cols), x, bias, y) }
}

/// Runs a GEMM kernel the table listed as runnable here.
#[allow(clippy::too_many_arguments)]
fn run_gemm<W: Weight>(
    k: GemmFn<W>,
    w: &[W],
    scales: &[f32],
    rows: usize,
    cols: usize,
    x: &[f32],
    n: usize,
    bias: &[f32],
    y: &mut [f32],
    ldy: usize,
) {
    // SAFETY: as in `run_gemv`.
    unsafe { k(&Matrix::scaled(w, scales, rows, cols), x, n, bias, y, ldy) }
}

#[test]
fn every_table_ends_in_portable_and_the_report_is_what_runs() {
    let b = kernels::backend();
    assert_eq!(b.gemv.f16, table::pick_gemv::<f16>().0);
    assert_eq!(b.gemv.int8, table::pick_gemv::<i8>().0);
    assert_eq!(b.gemm.int8, table::pick_gemm::<i8>().0);
    assert_eq!(
        table::gemvs::<f16>().last().map(|k| k.0),
        Some(Target::Portable)
    );
    // Each reported target is one this machine has, and the first runnable of its table.
    for (t, first) in [
        (b.gemv.f32, table::gemvs::<f32>()[0].0),
        (b.gemm.f16, table::gemms::<f16>()[0].0),
        (b.scores, table::SCORES.runnable()[0].0),
        (b.pool, table::POOL.runnable()[0].0),
        (b.read, table::XOR_PARTS.runnable()[0].0),
    ] {
        assert!(t.available());
        assert_eq!(t, first);
    }
    println!("backend: {b}");
}

/// A finite f16 of any kind: normal, subnormal, zero, either sign, now and then the largest
/// ones.
fn weight(rng: &mut Rng) -> f16 {
    match rng.below(16) {
        0 => f16::from_bits(rng.next_u64() as u16 & 0x83ff), // subnormal or zero
        1 => f16::from_bits(0x7bff ^ (rng.next_u64() as u16 & 0x8000)), // +-65504
        _ => f16::from_f32(rng.uniform() * 0.05),
    }
}

fn sum_abs(w: &[f16], x: &[f32]) -> f32 {
    w.iter().zip(x).map(|(a, b)| (a.to_f32() * b).abs()).sum()
}

fn close(fast: f32, slow: f32, n: usize, scale: f32) -> bool {
    let bound = 2.0 * n as f32 * f32::EPSILON / 2.0 * scale;
    (fast - slow).abs() <= bound.max(f32::MIN_POSITIVE)
}

fn check_gemv(rng: &mut Rng, rows: usize, cols: usize, x_scale: f32) {
    let w: Vec<f16> = (0..rows * cols).map(|_| weight(rng)).collect();
    let x: Vec<f32> = (0..cols).map(|_| rng.uniform() * x_scale).collect();
    let bias: Vec<f32> = (0..rows).map(|_| rng.uniform()).collect();
    let mut slow = vec![f32::NAN; rows];
    portable_rows(&Matrix::new(&w, rows, cols), &x, &bias, &mut slow);
    for (t, k) in table::gemvs::<f16>() {
        let mut fast = vec![f32::NAN; rows];
        run_gemv(k, &w, &[], rows, cols, &x, &bias, &mut fast);
        for r in 0..rows {
            let row = &w[r * cols..(r + 1) * cols];
            let scale = sum_abs(row, &x) + bias[r].abs();
            assert!(
                close(fast[r], slow[r], cols + 1, scale),
                "{t} gemv {rows}x{cols} (x scale {x_scale}) row {r}: fast {} portable {} (sum |wx| {scale})",
                fast[r],
                slow[r]
            );
        }
    }
}

#[test]
fn gemv_matches_portable_on_random_shapes() {
    println!("backend {:?}", kernels::backend());
    let mut rng = Rng::new(1);
    for _ in 0..300 {
        let rows = 1 + rng.below(70);
        let cols = 1 + rng.below(300);
        check_gemv(&mut rng, rows, cols, 1.0);
    }
}

#[test]
fn gemv_matches_portable_on_model_shapes() {
    let mut rng = Rng::new(2);
    for (rows, cols) in [
        (3072, 1184),
        (1024, 3072),
        (96, 768),
        (4, 768),
        (8, 768),
        (67, 4097),
    ] {
        check_gemv(&mut rng, rows, cols, 2.0);
    }
}

#[test]
fn gemv_matches_portable_with_large_or_odd_inputs() {
    let mut rng = Rng::new(3);
    // |x| beyond the integer route's bound, and columns beyond its copy of x.
    check_gemv(&mut rng, 37, 200, 1.0e5);
    check_gemv(&mut rng, 9, 4096 + 64, 1.0);
    // Tiny x (subnormal products) and exact zeros.
    check_gemv(&mut rng, 12, 96, 1.0e-36);
    check_gemv(&mut rng, 12, 96, 0.0);
}

#[test]
fn gemv_propagates_non_finite_inputs_like_portable() {
    let mut rng = Rng::new(4);
    let (rows, cols) = (16, 64);
    let w: Vec<f16> = (0..rows * cols).map(|_| weight(&mut rng)).collect();
    for bad in [f32::NAN, f32::INFINITY] {
        let mut x: Vec<f32> = (0..cols).map(|_| rng.uniform()).collect();
        x[5] = bad;
        let mut slow = vec![0.0; rows];
        portable_rows(&Matrix::new(&w, rows, cols), &x, &[], &mut slow);
        for (t, k) in table::gemvs::<f16>() {
            let mut fast = vec![0.0; rows];
            run_gemv(k, &w, &[], rows, cols, &x, &[], &mut fast);
            for r in 0..rows {
                assert_eq!(
                    fast[r].is_finite(),
                    slow[r].is_finite(),
                    "{t} row {r} with x = {bad}"
                );
            }
        }
    }
}

#[test]
fn gemv_clamps_to_short_buffers() {
    let w = vec![f16::ONE; 10 * 8];
    let x = vec![1.0; 8];
    // Fewer outputs than rows, fewer weights than rows * cols, short x: never reads past.
    for (_, k) in table::gemvs::<f16>() {
        let mut y = vec![0.0; 3];
        run_gemv(k, &w, &[], 10, 8, &x, &[], &mut y);
        assert_eq!(y, [8.0; 3]);
        let mut y = vec![0.0; 10];
        run_gemv(k, &w[..20], &[], 10, 8, &x, &[], &mut y);
        assert_eq!(y[..2], [8.0; 2]);
        run_gemv(k, &w, &[], 10, 8, &x[..3], &[], &mut y);
        assert_eq!(y, [3.0; 10]);
    }
}

#[test]
fn f16_widening_is_halfs_conversion_bit_for_bit() {
    assert_eq!(kernels::f16_widening_mismatches(), 0);
    let bytes: Vec<u8> = (0..=u16::MAX).flat_map(u16::to_le_bytes).collect();
    // One value short: the pairwise path and its tail.
    for (t, k) in table::F16_TO_F32.runnable() {
        for n in [65536, 65535] {
            let mut out = vec![f32::NAN; n];
            // SAFETY: a runnable kernel; `bytes` cut to twice `out`'s length.
            unsafe { k(&bytes[..2 * n], &mut out) };
            for (i, v) in out.iter().enumerate() {
                let want = f16::from_bits(i as u16).to_f32();
                assert_eq!(v.to_bits(), want.to_bits(), "{t} f16 {i:#06x}");
            }
        }
    }
}

#[test]
fn xor_read_matches_portable_and_a_plain_fold() {
    let mut rng = Rng::new(5);
    for len in [
        0,
        1,
        7,
        8,
        63,
        64,
        511,
        512,
        513,
        4096 + 3,
        100_003,
        1 << 20,
    ] {
        let bytes: Vec<u8> = (0..len).map(|_| rng.next_u64() as u8).collect();
        let plain = portable::xor_words(&bytes);
        assert_eq!(kernels::xor_read(&bytes), plain, "len {len}");
        let part = len / portable::READ_STREAMS / 64 * 64;
        let rest = portable::xor_words(&bytes[portable::READ_STREAMS * part..]);
        for (t, k) in table::XOR_PARTS.runnable() {
            // SAFETY: a runnable kernel; `part` as `kernels::xor_read` cuts it.
            let parts = unsafe { k(&bytes, part) };
            assert_eq!(parts ^ rest, plain, "{t} len {len}");
        }
    }
}

fn ulps(a: f32, b: f32) -> f32 {
    if a == b || (a.is_nan() && b.is_nan()) {
        return 0.0;
    }
    (a - b).abs() / (b.abs() * f32::EPSILON / 2.0).max(f32::MIN_POSITIVE)
}

/// Values over the ranges the model feeds: softmax arguments (<= 0), gate pre-activations, and
/// the edges (under- and overflow, NaN).
fn activation_inputs(rng: &mut Rng) -> Vec<f32> {
    let mut v: Vec<f32> = (0..5000)
        .map(|i| rng.uniform() * [1.0, 10.0, 90.0][i % 3])
        .collect();
    v.extend([
        0.0, -0.0, 1e-30, -1e-30, 0.125, -0.125, 0.1249, 88.3, -87.3, -87.4, -200.0, 200.0,
    ]);
    v.extend([f32::INFINITY, f32::NEG_INFINITY, f32::NAN]);
    v
}

#[test]
fn exp_is_within_two_ulp_of_libm_and_matches_its_twin() {
    use crate::kernels::exp;
    let mut rng = Rng::new(6);
    let x = activation_inputs(&mut rng);
    for ((t, k), shift) in table::EXP_SHIFTED
        .runnable()
        .into_iter()
        .flat_map(|k| [(k, 0.0), (k, 3.5)])
    {
        let mut fast = x.clone();
        // SAFETY: a runnable kernel.
        let sum = unsafe { k(&mut fast, shift) };
        let mut want_sum = 0.0f64;
        for (i, (&xi, &f)) in x.iter().zip(&fast).enumerate() {
            let arg = xi - shift;
            let twin = exp::exp(arg);
            let libm = libm::expf(arg);
            // Outside the normal range the kernel gives 0 / infinity by definition.
            if !(-87.33..=88.37).contains(&arg) {
                assert_eq!(f.to_bits(), twin.to_bits(), "{t} exp({arg}) lane {i}");
                continue;
            }
            assert!(ulps(f, libm) <= 2.0, "{t} exp({arg}) = {f}, libm {libm}");
            assert!(ulps(f, twin) <= 2.0, "exp({arg}) = {f}, twin {twin}");
            assert!(
                ulps(twin, libm) <= 2.0,
                "twin exp({arg}) = {twin}, libm {libm}"
            );
            want_sum += f as f64;
        }
        if sum.is_finite() {
            assert!(((sum as f64) - want_sum).abs() <= 1e-5 * want_sum.abs());
        }
    }
}

#[test]
fn sigmoid_and_tanh_match_libm() {
    use crate::kernels::exp;
    let mut rng = Rng::new(7);
    let x = activation_inputs(&mut rng);
    let kernels = table::SIGMOID
        .runnable()
        .into_iter()
        .zip(table::TANH.runnable());
    for ((target, sigmoid), (_, tanh)) in kernels {
        let mut s = x.clone();
        let mut t = x.clone();
        // SAFETY: runnable kernels (the two tables list the same targets).
        unsafe { (sigmoid(&mut s), tanh(&mut t)) };
        println!("{target}");
        for (i, &xi) in x.iter().enumerate() {
            if xi.is_nan() {
                assert!(s[i].is_nan() && t[i].is_nan());
                continue;
            }
            let want_s = 1.0 / (1.0 + libm::exp(-xi as f64));
            let want_t = libm::tanh(xi as f64);
            // Sigmoid: a few ulp of its value; below f32's normal range it may flush to 0.
            let es = (s[i] as f64 - want_s).abs();
            let bound = 4e-7 * want_s + f32::MIN_POSITIVE as f64;
            assert!(es <= bound, "sigmoid({xi}) = {} want {want_s}", s[i]);
            // Tanh: 1 - 2 / (e + 1) cancels to a few ulp of 1 absolute, at most ~2^3 relative
            // at |x| = 1/8, where the Taylor series takes over.
            let et = (t[i] as f64 - want_t).abs();
            assert!(
                et <= 1e-6 * want_t.abs().max(1e-30),
                "tanh({xi}) = {} want {want_t}",
                t[i]
            );
            assert!(ulps(s[i], exp::sigmoid(xi)) <= 4.0, "sigmoid twin at {xi}");
            // The twin rounds without FMA; through the cancellation that is the same bound.
            let twin = exp::tanh(xi) as f64;
            assert!(
                (t[i] as f64 - twin).abs() <= 1e-6 * twin.abs().max(1e-30),
                "tanh twin at {xi}"
            );
        }
    }
}

fn dot64(a: &[f32], b: &[f32]) -> (f64, f64) {
    let exact = a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum();
    let mag = a
        .iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 * *y as f64).abs())
        .sum();
    (exact, mag)
}

#[test]
fn scores_match_portable_and_f64() {
    let mut rng = Rng::new(8);
    for _ in 0..200 {
        let (m, n, k) = (1 + rng.below(20), 1 + rng.below(11), 1 + rng.below(100));
        let a: Vec<f32> = (0..m * k).map(|_| rng.uniform() * 3.0).collect();
        let b: Vec<f32> = (0..n * k).map(|_| rng.uniform() * 3.0).collect();
        let slow = {
            let mut o = vec![f32::NAN; m * n];
            portable::scores(&a, &b, k, &mut o);
            o
        };
        for (t, kernel) in table::SCORES.runnable() {
            let mut fast = vec![f32::NAN; m * n];
            // SAFETY: a runnable kernel.
            unsafe { kernel(&a, &b, k, &mut fast) };
            for i in 0..m {
                for j in 0..n {
                    let (exact, mag) = dot64(&a[i * k..(i + 1) * k], &b[j * k..(j + 1) * k]);
                    // Each path: products rounded at most once, n-term summation (see the top).
                    let bound = 2.0 * k as f64 * f32::EPSILON as f64 * mag + 1e-30;
                    for (name, got) in [("fast", fast[i * n + j]), ("portable", slow[i * n + j])] {
                        let err = (got as f64 - exact).abs();
                        assert!(
                            err <= bound,
                            "{t} {name} scores {m}x{n}x{k} [{i},{j}]: {got} vs {exact}"
                        );
                    }
                }
            }
        }
    }
    // A too-short output is filled as far as it reaches, never past.
    let mut short = vec![0.0; 3];
    kernels::scores(&[1.0; 8], &[1.0; 16], 4, &mut short);
    assert_eq!(short, [4.0; 3]);
}

#[test]
fn pool_matches_portable_and_scale_add_token_by_token() {
    let mut rng = Rng::new(9);
    for case in 0..200 {
        let (k, nt) = (1 + rng.below(100), rng.below(11));
        // Some blocks without any rescale (the kernel's fast case), some with.
        let s: Vec<f32> = (0..nt)
            .map(|_| {
                if case % 2 == 0 || rng.below(3) > 0 {
                    1.0
                } else {
                    rng.uniform().abs()
                }
            })
            .collect();
        let w: Vec<f32> = (0..nt).map(|_| rng.uniform().abs()).collect();
        let b: Vec<f32> = (0..nt * k).map(|_| rng.uniform() * 3.0).collect();
        let g0: Vec<f32> = (0..k).map(|_| rng.uniform()).collect();
        let mut slow = g0.clone();
        portable::pool(&mut slow, &s, &w, &b);
        let kernels = table::POOL
            .runnable()
            .into_iter()
            .zip(table::SCALE_ADD.runnable());
        for ((target, pool), (_, scale_add)) in kernels {
            let (mut fast, mut steps) = (g0.clone(), g0.clone());
            // SAFETY: runnable kernels (the two tables list the same targets).
            unsafe { pool(&mut fast, &s, &w, &b) };
            for t in 0..nt {
                // SAFETY: as above.
                unsafe { scale_add(&mut steps, s[t], w[t], &b[t * k..(t + 1) * k]) };
            }
            // Each pooling kernel is its target's scale_add, token by token, bit for bit.
            assert_eq!(fast, steps, "{target} pool k {k} nt {nt}");
        }
        for c in 0..k {
            let (mut exact, mut mag) = (g0[c] as f64, g0[c].abs() as f64);
            for t in 0..nt {
                exact = s[t] as f64 * exact + w[t] as f64 * b[t * k + c] as f64;
                mag = s[t] as f64 * mag + (w[t] as f64 * b[t * k + c] as f64).abs();
            }
            let bound = 2.0 * (nt + 1) as f64 * f32::EPSILON as f64 * mag + 1e-30;
            assert!(
                (slow[c] as f64 - exact).abs() <= bound,
                "portable pool k {k} col {c}"
            );
        }
    }
}

#[test]
fn scores_do_not_depend_on_the_blocking() {
    let mut rng = Rng::new(10);
    let (m, n, k) = (16, 11, 77);
    let a: Vec<f32> = (0..m * k).map(|_| rng.uniform()).collect();
    let b: Vec<f32> = (0..n * k).map(|_| rng.uniform()).collect();
    let mut whole = vec![0.0; m * n];
    kernels::scores(&a, &b, k, &mut whole);
    for j in 0..n {
        let mut one = vec![0.0; m];
        kernels::scores(&a, &b[j * k..(j + 1) * k], k, &mut one);
        for i in 0..m {
            assert_eq!(
                one[i].to_bits(),
                whole[i * n + j].to_bits(),
                "score [{i},{j}]"
            );
        }
    }
}

#[test]
fn gemm_matches_portable_and_its_columns_are_gemv_independent_of_n() {
    let mut rng = Rng::new(11);
    for _ in 0..100 {
        let (rows, cols, n) = (1 + rng.below(20), 1 + rng.below(90), 1 + rng.below(9));
        let w: Vec<f16> = (0..rows * cols).map(|_| weight(&mut rng)).collect();
        let x: Vec<f32> = (0..n * cols).map(|_| rng.uniform()).collect();
        let bias: Vec<f32> = (0..rows).map(|_| rng.uniform()).collect();
        let ldy = rows + rng.below(3);
        let mut slow = vec![0.0; n * ldy];
        run_gemm(
            table::portable_gemm::<f16>(),
            &w,
            &[],
            rows,
            cols,
            &x,
            n,
            &bias,
            &mut slow,
            ldy,
        );
        for (t, k) in table::gemms::<f16>() {
            let mut fast = vec![0.0; n * ldy];
            run_gemm(k, &w, &[], rows, cols, &x, n, &bias, &mut fast, ldy);
            for v in 0..n {
                let xv = &x[v * cols..(v + 1) * cols];
                let mut single = vec![0.0; rows];
                run_gemm(k, &w, &[], rows, cols, xv, 1, &bias, &mut single, rows);
                // The portable GEMM's columns are the portable loop's, bit for bit.
                let mut loop_ = vec![0.0; rows];
                portable_rows(&Matrix::new(&w, rows, cols), xv, &bias, &mut loop_);
                assert_eq!(
                    &slow[v * ldy..v * ldy + rows],
                    &loop_[..],
                    "portable gemm [{v}]"
                );
                for r in 0..rows {
                    let (f, p) = (fast[v * ldy + r], slow[v * ldy + r]);
                    let scale = sum_abs(&w[r * cols..(r + 1) * cols], xv) + bias[r].abs();
                    assert!(
                        close(f, p, cols + 1, scale),
                        "{t} gemm {rows}x{cols} n {n} [{v},{r}]"
                    );
                    assert_eq!(
                        f.to_bits(),
                        single[r].to_bits(),
                        "{t} gemm vector {v} alone, row {r}"
                    );
                }
            }
        }
    }
}

#[test]
fn all_finite_finds_every_bad_value() {
    let mut rng = Rng::new(12);
    for len in [0, 1, 7, 31, 32, 33, 100, 768] {
        let v: Vec<f32> = (0..len).map(|_| rng.uniform() * 1e30).collect();
        for (t, k) in table::ALL_FINITE.runnable() {
            // SAFETY: a runnable kernel.
            let finite = |x: &[f32]| unsafe { k(x) };
            assert!(finite(&v), "{t} len {len}");
            for at in 0..len {
                for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                    let mut w = v.clone();
                    w[at] = bad;
                    assert!(!finite(&w), "{t} len {len}: {bad} at {at}");
                }
            }
        }
    }
}

/// Int8 rows: each value anywhere in [-127, 127], now and then the extremes.
fn int8_matrix(rng: &mut Rng, rows: usize, cols: usize) -> (Vec<i8>, Vec<f32>) {
    let q = (0..rows * cols)
        .map(|_| match rng.below(8) {
            0 => 127,
            1 => -127,
            _ => (rng.below(255) as i32 - 127) as i8,
        })
        .collect();
    let scales = (0..rows).map(|_| rng.uniform().abs() * 1e-2).collect();
    (q, scales)
}

/// Both paths widen every int8 exactly and round each product `q * x` at most once, then
/// differ in the association of the sum: at most `2 (n + 1) u sum |q x|` apart before the
/// scale (as for f16), which then multiplies both sums alike (one more rounding each), plus
/// the bias's addition: the bound below is that, on `|s| sum |q x| + |bias|`.
/// With `n == 1` every runnable GEMV, else every runnable GEMM, against the portable twin;
/// the kernels that quantise `x` are held to their integer twin instead (`int8_check.rs`).
fn check_int8(rng: &mut Rng, rows: usize, cols: usize, n: usize) {
    let (q, scales) = int8_matrix(rng, rows, cols);
    let x: Vec<f32> = (0..n * cols).map(|_| rng.uniform() * 2.0).collect();
    let bias: Vec<f32> = (0..rows).map(|_| rng.uniform()).collect();
    let run = |gemv: Option<GemvFn<i8>>, gemm: Option<GemmFn<i8>>| {
        let mut y = vec![f32::NAN; n * rows];
        match (gemv, gemm) {
            (Some(k), _) => run_gemv(k, &q, &scales, rows, cols, &x, &bias, &mut y),
            (_, Some(k)) => run_gemm(k, &q, &scales, rows, cols, &x, n, &bias, &mut y, rows),
            _ => {}
        }
        y
    };
    let slow = if n == 1 {
        let mut y = vec![f32::NAN; rows];
        portable_rows(&Matrix::scaled(&q, &scales, rows, cols), &x, &bias, &mut y);
        y
    } else {
        run(None, Some(table::portable_gemm::<i8>()))
    };
    let fast: Vec<(Target, Vec<f32>)> = if n == 1 {
        table::gemvs::<i8>()
            .into_iter()
            .map(|(t, k)| (t, run(Some(k), None)))
            .collect()
    } else {
        table::gemms::<i8>()
            .into_iter()
            .map(|(t, k)| (t, run(None, Some(k))))
            .collect()
    };
    for (t, fast) in &fast {
        for v in 0..n {
            for r in 0..rows {
                let row = &q[r * cols..(r + 1) * cols];
                let xv = &x[v * cols..(v + 1) * cols];
                let mag: f32 = row.iter().zip(xv).map(|(a, b)| (*a as f32 * b).abs()).sum();
                let scale = scales[r] * mag + bias[r].abs();
                let (f, s) = (fast[v * rows + r], slow[v * rows + r]);
                assert!(
                    close(f, s, cols + 3, scale),
                    "{t} int8 {rows}x{cols} n={n} row {r} vector {v}: fast {f} portable {s}"
                );
                // The result is the scaled int8 product: against f64, within the same bound.
                let exact = scales[r] as f64
                    * row
                        .iter()
                        .zip(xv)
                        .map(|(a, b)| *a as f64 * *b as f64)
                        .sum::<f64>()
                    + bias[r] as f64;
                assert!(
                    close(s, exact as f32, cols + 3, scale),
                    "int8 {rows}x{cols} row {r}: portable {s} exact {exact}"
                );
            }
        }
    }
}

#[test]
fn int8_gemv_matches_portable_and_f64() {
    let mut rng = Rng::new(11);
    for _ in 0..200 {
        let rows = 1 + rng.below(40);
        let cols = 1 + rng.below(300);
        check_int8(&mut rng, rows, cols, 1);
    }
    for (rows, cols) in [(3072, 1184), (1024, 3072), (3, 4097), (5, 64), (7, 63)] {
        check_int8(&mut rng, rows, cols, 1);
    }
}

#[test]
fn int8_gemm_matches_portable_and_gemv() {
    let mut rng = Rng::new(12);
    for _ in 0..100 {
        let rows = 1 + rng.below(20);
        let cols = 1 + rng.below(200);
        let n = 2 + rng.below(7);
        check_int8(&mut rng, rows, cols, n);
    }
    // Each column of the GEMM is that vector's GEMV (same kernel family, same association).
    let (rows, cols, n) = (9, 77, 5);
    let (q, scales) = int8_matrix(&mut rng, rows, cols);
    let x: Vec<f32> = (0..n * cols).map(|_| rng.uniform()).collect();
    let mut y = vec![0.0; n * rows];
    run_gemm(
        table::portable_gemm::<i8>(),
        &q,
        &scales,
        rows,
        cols,
        &x,
        n,
        &[],
        &mut y,
        rows,
    );
    for v in 0..n {
        let mut one = vec![0.0; rows];
        run_gemv(
            i8::PRODUCTS.portable.gemv,
            &q,
            &scales,
            rows,
            cols,
            &x[v * cols..],
            &[],
            &mut one,
        );
        assert_eq!(&y[v * rows..(v + 1) * rows], &one[..], "vector {v}");
    }
}

#[test]
fn int8_kernels_clamp_to_short_buffers() {
    let mut rng = Rng::new(13);
    let (q, scales) = int8_matrix(&mut rng, 8, 40);
    let x = vec![1.0; 40];
    // Fewer outputs than rows, and a matrix shorter than its shape: no panic, no write past.
    for ((_, gemv), (_, gemm)) in table::gemvs::<i8>().into_iter().zip(table::gemms::<i8>()) {
        let mut y = vec![0.0; 3];
        run_gemv(gemv, &q, &scales, 8, 40, &x, &[], &mut y);
        let mut y = vec![7.0; 8];
        run_gemv(gemv, &q[..100], &scales, 8, 40, &x, &[], &mut y);
        assert_eq!(y[2..], [7.0; 6], "rows past the matrix stay untouched");
        let mut y = vec![0.0; 5];
        run_gemm(gemm, &q, &scales, 8, 40, &x, 1, &[], &mut y, 8);
    }
}

#[test]
fn f32_weight_products_match_f64() {
    let mut rng = Rng::new(14);
    let (rows, cols, n) = (7, 131, 3);
    let w: Vec<f32> = (0..rows * cols).map(|_| rng.uniform()).collect();
    let x: Vec<f32> = (0..n * cols).map(|_| rng.uniform()).collect();
    let bias: Vec<f32> = (0..rows).map(|_| rng.uniform()).collect();
    for ((t, gemv), (_, gemm)) in table::gemvs::<f32>().into_iter().zip(table::gemms::<f32>()) {
        let mut y = vec![0.0; n * rows];
        run_gemm(gemm, &w, &[], rows, cols, &x, n, &bias, &mut y, rows);
        for v in 0..n {
            let mut one = vec![0.0; rows];
            run_gemv(gemv, &w, &[], rows, cols, &x[v * cols..], &bias, &mut one);
            assert_eq!(&y[v * rows..(v + 1) * rows], &one[..], "{t}");
            for r in 0..rows {
                let (exact, mag) =
                    dot64(&w[r * cols..(r + 1) * cols], &x[v * cols..(v + 1) * cols]);
                let bound = 2.0 * (cols + 1) as f64 * f32::EPSILON as f64 * (mag + 1.0);
                assert!((one[r] as f64 - exact - bias[r] as f64).abs() <= bound);
            }
        }
    }
}

#[test]
fn a_gemm_by_rows_is_each_vectors_gemv_and_clamps_like_the_gemm() {
    use super::gemm::{gemm, ByRows};
    use super::int16_activations::Int16Portable;
    let mut rng = Rng::new(14);
    let (rows, cols, n) = (9, 77, 5);
    let (q, scales) = int8_matrix(&mut rng, rows, cols);
    let x: Vec<f32> = (0..n * cols).map(|_| rng.uniform()).collect();
    let bias: Vec<f32> = (0..rows).map(|_| rng.uniform()).collect();
    let m = Matrix::scaled(&q, &scales, rows, cols);
    let ldy = rows + 2;
    let mut y = vec![7.0; n * ldy];
    // SAFETY: the portable integer twin runs anywhere.
    unsafe { gemm::<i8, ByRows<Int16Portable>>(&m, &x, n, &bias, &mut y, ldy) };
    for v in 0..n {
        let mut one = vec![0.0; rows];
        // SAFETY: as above.
        unsafe { gemv::<i8, Int16Portable>(&m, &x[v * cols..], &bias, &mut one) };
        assert_eq!(&y[v * ldy..v * ldy + rows], &one[..], "vector {v}");
        assert_eq!(&y[v * ldy + rows..(v + 1) * ldy], [7.0; 2], "the gap stays");
    }
    // Too short a `y` for the shapes: the portable fallback, as far as `y` reaches.
    let mut short = vec![0.0; 2 * ldy];
    let mut want = short.clone();
    // SAFETY: as above.
    unsafe { gemm::<i8, ByRows<Int16Portable>>(&m, &x, n, &bias, &mut short, ldy) };
    run_gemm(
        table::portable_gemm::<i8>(),
        &q,
        &scales,
        rows,
        cols,
        &x,
        n,
        &bias,
        &mut want,
        ldy,
    );
    assert_eq!(short, want);
}
