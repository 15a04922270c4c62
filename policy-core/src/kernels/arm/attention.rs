//! The attention's f32 hot loops on Helium (MVE, the Cortex-M55 / M85): the scores (each
//! `q . k` over tokens), the online softmax's pooling of tokens into an accumulator row, and the
//! softmax's `exp` (four lanes at a time). Four f32 lanes per `q` register, eight registers:
//!
//! - **scores**: 2 x 2 tiles (two score rows against two tokens: four accumulators, two row
//!   loads, two token loads: `VLDRW` x 4 and `VFMA` x 4 per four columns, 16 multiply-adds in
//!   9 instructions with the `LE`). Every score is formed the same way whatever tile it is in:
//!   one four-lane fused accumulator over the columns in fours, the lanes added as the portable
//!   `dot_f32` adds them (`(l0 + l1) + (l2 + l3)`), then the columns past the last four one by
//!   one (unfused), so a score does not depend on the blocking. Against the portable twin the
//!   only difference is the fusing (each product rounded once, not twice): both stay within
//!   `2 k eps sum |a b|` of the exact dot product, the bound the tests hold them to.
//! - **pool**: four tokens at a time with the row `g` held in four registers, 16 columns a turn
//!   (four row loads, 16 token loads, 16 `VFMA` by a scalar weight, four stores: 64
//!   multiply-adds in 41 instructions). Per element and token the arithmetic is
//!   `g = fma(b, w, s * g)` (the `s * g` skipped when the block has no rescale, which is exact)
//!   whatever the blocking, the same as x86's AVX2 kernel: a block with a rescale goes token by
//!   token through the one-token loop, the columns past the last four through the FPU's scalar
//!   `VMUL` / `VFMA`.
//! - **exp**: Cephes' `expf` as `exp.rs` writes it, the polynomial in fused multiply-adds, four
//!   lanes at a time; within 2 ulp of the correctly rounded value like the scalar twin, so the
//!   two differ by at most 4 ulp (checked on the core: `attention_check.rs`). The GRU's
//!   sigmoid and tanh take it too (their divides lane by lane: MVE has none).
//! - **copy** and **finite check**: CAP's gathering of tokens into a block, and each incoming
//!   token's check, 16 and 8 values a turn (exact: the portable ones' results).
//!
//! Registers: the asm names `q0`-`q7` itself (stable Rust has no register class for MVE's
//! `q` registers) and declares them clobbered as `d0`-`d15`; `lr` is the low-overhead loop's
//! counter (`DLS` / `LE`: no compare, no branch per turn).

use core::arch::asm;

use super::super::attention::{self, ScoreKernel};
use super::super::exp;

/// Attention scores on Helium (see the module docs).
///
/// # Safety
/// MVE with floating point is available (`arm_mve`).
pub(crate) unsafe fn scores(a: &[f32], b: &[f32], k: usize, out: &mut [f32]) {
    // SAFETY: the target is there (our contract), the skeleton's.
    unsafe { attention::scores::<ScoresMve>(a, b, k, out) }
}

/// The score tile on Helium.
pub(crate) struct ScoresMve;

/// `(l0 + l1) + (l2 + l3)`, then the leftover columns one by one: `dot_f32`'s order.
#[inline(always)]
fn finish(l: [f32; 4], a: &[f32], b: &[f32]) -> f32 {
    let mut s = (l[0] + l[1]) + (l[2] + l[3]);
    for (x, y) in a.iter().zip(b) {
        s += x * y;
    }
    s
}

/// Four columns of the 2 x 2 score tile: two row loads, two token loads, four `VFMA`s.
macro_rules! four2x2 {
    () => {
        concat!(
            "vldrw.u32 q4, [{a0}], #16\n",
            "vldrw.u32 q6, [{b0}], #16\n",
            "vfma.f32 q0, q4, q6\n",
            "vldrw.u32 q7, [{b1}], #16\n",
            "vfma.f32 q1, q4, q7\n",
            "vldrw.u32 q5, [{a1}], #16\n",
            "vfma.f32 q2, q5, q6\n",
            "vfma.f32 q3, q5, q7\n",
        )
    };
}

/// The four-lane sums of rows `a0`, `a1` against tokens `b0`, `b1` over `n4` fours of
/// columns, as `[a0 b0, a0 b1, a1 b0, a1 b1]`.
///
/// # Safety
/// Each pointer has `4 n4` readable f32; `n4 > 0`; MVE is available.
#[inline(always)]
unsafe fn sums2x2(a: [*const f32; 2], b: [*const f32; 2], n4: usize) -> [[f32; 4]; 4] {
    let mut acc = [[0f32; 4]; 4];
    // SAFETY: every load is inside the four rows' `4 n4` values (each pointer advances 16
    // bytes per four columns, `n4` of them); `VLDRW` needs only element alignment (f32's); the
    // stores fill `acc`, 64 bytes. Writes only its operands, q0-q7, `lr` and the flags; no
    // stack.
    unsafe {
        asm!(
            "vmov.i32 q0, #0",
            "vmov.i32 q1, #0",
            "vmov.i32 q2, #0",
            "vmov.i32 q3, #0",
            // Two fours a turn (the same lane-wise order as one at a time), then an odd one.
            "lsrs {n2}, {n}, #1",
            "beq 3f",
            "dls lr, {n2}",
            "2:",
            four2x2!(),
            four2x2!(),
            "le lr, 2b",
            "3:",
            "lsls {n}, {n}, #31",
            "beq 4f",
            four2x2!(),
            "4:",
            "vstrw.32 q0, [{o}]",
            "vstrw.32 q1, [{o}, #16]",
            "vstrw.32 q2, [{o}, #32]",
            "vstrw.32 q3, [{o}, #48]",
            n = inout(reg) n4 => _,
            n2 = out(reg) _,
            a0 = inout(reg) a[0] => _,
            a1 = inout(reg) a[1] => _,
            b0 = inout(reg) b[0] => _,
            b1 = inout(reg) b[1] => _,
            o = in(reg) acc.as_mut_ptr(),
            out("lr") _,
            out("d0") _, out("d1") _, out("d2") _, out("d3") _,
            out("d4") _, out("d5") _, out("d6") _, out("d7") _,
            out("d8") _, out("d9") _, out("d10") _, out("d11") _,
            out("d12") _, out("d13") _, out("d14") _, out("d15") _,
            options(nostack),
        );
    }
    acc
}

/// The four-lane sums of row `a` against token `b` over `n4` fours of columns.
///
/// # Safety
/// Both pointers have `4 n4` readable f32; `n4 > 0`; MVE is available.
#[inline(always)]
unsafe fn sums1x1(a: *const f32, b: *const f32, n4: usize) -> [f32; 4] {
    let mut acc = [0f32; 4];
    // SAFETY: as `sums2x2`, for one row and one token; the store fills `acc`, 16 bytes.
    unsafe {
        asm!(
            "vmov.i32 q0, #0",
            "dls lr, {n}",
            "2:",
            "vldrw.u32 q4, [{a}], #16",
            "vldrw.u32 q6, [{b}], #16",
            "vfma.f32 q0, q4, q6",
            "le lr, 2b",
            "vstrw.32 q0, [{o}]",
            n = in(reg) n4,
            a = inout(reg) a => _,
            b = inout(reg) b => _,
            o = in(reg) acc.as_mut_ptr(),
            out("lr") _,
            out("d0") _, out("d1") _, out("d8") _, out("d9") _,
            out("d12") _, out("d13") _,
            options(nostack),
        );
    }
    acc
}

impl ScoreKernel for ScoresMve {
    #[inline(always)]
    unsafe fn tile<const M: usize, const N: usize>(
        a: &[f32],
        b: &[f32],
        k: usize,
        i0: usize,
        j0: usize,
    ) -> [[f32; N]; M] {
        let (n4, main) = (k / 4, k / 4 * 4);
        let row = |i: usize| &a[(i0 + i) * k..(i0 + i + 1) * k];
        let tok = |j: usize| &b[(j0 + j) * k..(j0 + j + 1) * k];
        let mut out = [[0f32; N]; M];
        let mut lanes = [[[0f32; 4]; N]; M];
        if n4 > 0 {
            let mut i = 0;
            while i < M {
                let mut j = 0;
                while j < N {
                    if i + 1 < M && j + 1 < N {
                        // SAFETY: rows i0 + i, i0 + i + 1 and tokens j0 + j, j0 + j + 1 are
                        // inside `a` and `b` (the slices above would have panicked otherwise),
                        // each with k >= 4 n4 values; MVE is there (our contract).
                        let s = unsafe {
                            sums2x2(
                                [row(i).as_ptr(), row(i + 1).as_ptr()],
                                [tok(j).as_ptr(), tok(j + 1).as_ptr()],
                                n4,
                            )
                        };
                        lanes[i][j] = s[0];
                        lanes[i][j + 1] = s[1];
                        lanes[i + 1][j] = s[2];
                        lanes[i + 1][j + 1] = s[3];
                        j += 2;
                    } else {
                        // SAFETY: as above, one row and one token.
                        lanes[i][j] = unsafe { sums1x1(row(i).as_ptr(), tok(j).as_ptr(), n4) };
                        if i + 1 < M {
                            // SAFETY: as above, the next row.
                            lanes[i + 1][j] =
                                unsafe { sums1x1(row(i + 1).as_ptr(), tok(j).as_ptr(), n4) };
                        }
                        j += 1;
                    }
                }
                i += 2;
            }
        }
        for (i, o) in out.iter_mut().enumerate() {
            for (j, v) in o.iter_mut().enumerate() {
                *v = finish(lanes[i][j], &row(i)[main..], &tok(j)[main..]);
            }
        }
        out
    }
}

/// `g = w * b + g` over `16 n16` columns for four tokens in turn (the rows at `b`), `g` held in
/// q0-q3 across the four.
///
/// # Safety
/// `g` and the four token pointers have `16 n16` f32 (`g` writable); `n16 > 0`; MVE is there.
#[inline(always)]
unsafe fn pool4(g: *mut f32, b: [*const f32; 4], w: [f32; 4], n16: usize) {
    macro_rules! token {
        ($b:literal, $w:literal) => {
            concat!(
                "vldrw.u32 q4, [{",
                $b,
                "}], #16\n",
                "vfma.f32 q0, q4, {",
                $w,
                "}\n",
                "vldrw.u32 q5, [{",
                $b,
                "}], #16\n",
                "vfma.f32 q1, q5, {",
                $w,
                "}\n",
                "vldrw.u32 q6, [{",
                $b,
                "}], #16\n",
                "vfma.f32 q2, q6, {",
                $w,
                "}\n",
                "vldrw.u32 q7, [{",
                $b,
                "}], #16\n",
                "vfma.f32 q3, q7, {",
                $w,
                "}\n",
            )
        };
    }
    // SAFETY: each token pointer advances 64 bytes a turn and `g` 64 (loaded, then stored back
    // through the post-incremented pointer), for `n16` turns: inside the `16 n16` values each
    // has. Element alignment suffices for `VLDRW` / `VSTRW`. Writes `g`'s values, its operands,
    // q0-q7, `lr` and the flags; no stack.
    unsafe {
        asm!(
            "dls lr, {n}",
            "2:",
            "vldrw.u32 q0, [{g}]",
            "vldrw.u32 q1, [{g}, #16]",
            "vldrw.u32 q2, [{g}, #32]",
            "vldrw.u32 q3, [{g}, #48]",
            token!("b0", "w0"),
            token!("b1", "w1"),
            token!("b2", "w2"),
            token!("b3", "w3"),
            "vstrw.32 q0, [{g}], #16",
            "vstrw.32 q1, [{g}], #16",
            "vstrw.32 q2, [{g}], #16",
            "vstrw.32 q3, [{g}], #16",
            "le lr, 2b",
            n = in(reg) n16,
            g = inout(reg) g => _,
            b0 = inout(reg) b[0] => _,
            b1 = inout(reg) b[1] => _,
            b2 = inout(reg) b[2] => _,
            b3 = inout(reg) b[3] => _,
            w0 = in(reg) w[0].to_bits(),
            w1 = in(reg) w[1].to_bits(),
            w2 = in(reg) w[2].to_bits(),
            w3 = in(reg) w[3].to_bits(),
            out("lr") _,
            out("d0") _, out("d1") _, out("d2") _, out("d3") _,
            out("d4") _, out("d5") _, out("d6") _, out("d7") _,
            out("d8") _, out("d9") _, out("d10") _, out("d11") _,
            out("d12") _, out("d13") _, out("d14") _, out("d15") _,
            options(nostack),
        );
    }
}

/// `g = w * b + s * g` over `4 n4` columns for one token.
///
/// # Safety
/// `g` and `b` have `4 n4` f32 (`g` writable); `n4 > 0`; MVE is there.
#[inline(always)]
unsafe fn pool1(g: *mut f32, b: *const f32, s: f32, w: f32, n4: usize) {
    // SAFETY: `g` and `b` advance 16 bytes a turn for `n4` turns, inside their `4 n4` values.
    // Writes `g`'s values, its operands, q0, q1, `lr` and the flags; no stack.
    unsafe {
        asm!(
            "dls lr, {n}",
            "2:",
            "vldrw.u32 q0, [{g}]",
            "vldrw.u32 q1, [{b}], #16",
            "vmul.f32 q0, q0, {s}",
            "vfma.f32 q0, q1, {w}",
            "vstrw.32 q0, [{g}], #16",
            "le lr, 2b",
            n = in(reg) n4,
            g = inout(reg) g => _,
            b = inout(reg) b => _,
            s = in(reg) s.to_bits(),
            w = in(reg) w.to_bits(),
            out("lr") _,
            out("d0") _, out("d1") _, out("d2") _, out("d3") _,
            options(nostack),
        );
    }
}

/// `w * b + s * g` on the FPU, the vector loops' arithmetic for one element.
#[inline(always)]
fn fma_scaled(g: f32, b: f32, s: f32, w: f32) -> f32 {
    let mut y = g;
    // SAFETY: two FPU instructions on S registers; no memory, stack or flags (`VMUL`, `VFMA`
    // on S registers set no flags); every `arm_mve` core has a single-precision FPU.
    unsafe {
        asm!(
            "vmul.f32 {y}, {y}, {s}",
            "vfma.f32 {y}, {b}, {w}",
            y = inout(sreg) y,
            b = in(sreg) b,
            s = in(sreg) s,
            w = in(sreg) w,
            options(pure, nomem, nostack, preserves_flags),
        );
    }
    y
}

/// One token into `g` (`g = w * b + s * g` per element): the vector loop over the fours, the
/// FPU for the rest.
#[inline(always)]
fn pool_token(g: &mut [f32], b: &[f32], s: f32, w: f32) {
    let n = g.len().min(b.len());
    let n4 = n / 4;
    if n4 > 0 {
        // SAFETY: `g` and `b` have at least `4 n4` values; MVE is there (the table only lists
        // this kernel where `arm_mve` is set).
        unsafe { pool1(g.as_mut_ptr(), b.as_ptr(), s, w, n4) };
    }
    for (y, x) in g[4 * n4..n].iter_mut().zip(&b[4 * n4..n]) {
        *y = fma_scaled(*y, *x, s, w);
    }
}

/// The pooling kernel (`crate::kernels::attention::Pool`) on Helium (see the module docs).
///
/// # Safety
/// MVE with floating point is available (`arm_mve`).
pub(crate) unsafe fn pool(g: &mut [f32], s: &[f32], w: &[f32], b: &[f32]) {
    let k = g.len();
    if k == 0 {
        return;
    }
    let nt = w.len().min(b.len() / k);
    let tok = |t: usize| &b[t * k..(t + 1) * k];
    let (n16, main) = (k / 16, k / 16 * 16);
    // Runs of tokens without a rescale four at a time; a rescaled token, and what is left of a
    // run, one by one. The per-element arithmetic is the same either way.
    let mut t = 0;
    while t < nt {
        let scale = s.get(t).copied().unwrap_or(1.0);
        let four = t + 4 <= nt && (t..t + 4).all(|u| s.get(u).copied().unwrap_or(1.0) == 1.0);
        if !four {
            pool_token(g, tok(t), scale, w[t]);
            t += 1;
            continue;
        }
        if n16 > 0 {
            // SAFETY: tokens t..t + 4 are inside `b` (nt * k <= b.len()), `g` has k >= main
            // values; MVE is there (our contract).
            unsafe {
                pool4(
                    g.as_mut_ptr(),
                    [
                        tok(t).as_ptr(),
                        tok(t + 1).as_ptr(),
                        tok(t + 2).as_ptr(),
                        tok(t + 3).as_ptr(),
                    ],
                    [w[t], w[t + 1], w[t + 2], w[t + 3]],
                    n16,
                )
            };
        }
        // The columns past the sixteens, token by token (a factor of 1: exact, the same bits).
        for (u, wu) in w.iter().enumerate().skip(t).take(4) {
            pool_token(&mut g[main..], &tok(u)[main..], 1.0, *wu);
        }
        t += 4;
    }
}

/// `dst = src` over the common length: 16 values a turn through q0-q3, the rest in Rust.
///
/// # Safety
/// MVE is available (`arm_mve`).
pub(crate) unsafe fn copy(dst: &mut [f32], src: &[f32]) {
    let n = dst.len().min(src.len());
    let n16 = n / 16;
    if n16 > 0 {
        // SAFETY: both pointers advance 64 bytes a turn for `n16` turns, inside their `n`
        // values; writes `dst`'s values, its operands, q0-q3, `lr` and the flags; no stack.
        unsafe {
            asm!(
                "dls lr, {n}",
                "2:",
                "vldrw.u32 q0, [{s}], #16",
                "vldrw.u32 q1, [{s}], #16",
                "vldrw.u32 q2, [{s}], #16",
                "vldrw.u32 q3, [{s}], #16",
                "vstrw.32 q0, [{d}], #16",
                "vstrw.32 q1, [{d}], #16",
                "vstrw.32 q2, [{d}], #16",
                "vstrw.32 q3, [{d}], #16",
                "le lr, 2b",
                n = in(reg) n16,
                s = inout(reg) src.as_ptr() => _,
                d = inout(reg) dst.as_mut_ptr() => _,
                out("lr") _,
                out("d0") _, out("d1") _, out("d2") _, out("d3") _,
                out("d4") _, out("d5") _, out("d6") _, out("d7") _,
                options(nostack),
            );
        }
    }
    for (d, v) in dst[16 * n16..n].iter_mut().zip(&src[16 * n16..n]) {
        *d = *v;
    }
}

/// The exp's constants as its asm loads them: three vectors (the clamp's bounds, the rounding's
/// half), then the scalars at byte offsets 48.. (`log2 e`, `-ln2` in two parts, the
/// polynomial, 1).
#[repr(C, align(16))]
struct ExpConstants([f32; 22]);

static EXP_CONSTANTS: ExpConstants = ExpConstants([
    exp::EXP_LO,
    exp::EXP_LO,
    exp::EXP_LO,
    exp::EXP_LO,
    exp::EXP_HI,
    exp::EXP_HI,
    exp::EXP_HI,
    exp::EXP_HI,
    0.5,
    0.5,
    0.5,
    0.5,
    exp::LOG2E,
    -exp::LN2_HI,
    -exp::LN2_LO,
    exp::P[0],
    exp::P[1],
    exp::P[2],
    exp::P[3],
    exp::P[4],
    exp::P[5],
    1.0,
]);

/// `exp` of four values, as `exp.rs`'s vector kernels compute it (see the module docs).
#[inline(always)]
fn exp_lanes(x: [f32; 4]) -> [f32; 4] {
    let mut out = [0f32; 4];
    // SAFETY: the loads read the 16 bytes of `x` and the 88 of `EXP_CONSTANTS` (the offsets
    // below), the store writes the 16 of `out`; writes its operands, q0-q3 and nothing else;
    // no stack, no flags.
    unsafe {
        asm!(
            "vldrw.u32 q0, [{x}]",
            // Clamp to [lo, hi] (NaN lanes are patched afterwards, in Rust).
            "vldrw.u32 q3, [{c}]",
            "vmaxnm.f32 q1, q0, q3",
            "vldrw.u32 q3, [{c}, #16]",
            "vminnm.f32 q1, q1, q3",
            // n = floor(x log2e + 0.5).
            "vldrw.u32 q2, [{c}, #32]",
            "ldr {t}, [{c}, #48]",
            "vfma.f32 q2, q1, {t}",
            "vrintm.f32 q2, q2",
            // r = x - n ln2_hi - n ln2_lo, each step one rounding.
            "ldr {t}, [{c}, #52]",
            "vfma.f32 q1, q2, {t}",
            "ldr {t}, [{c}, #56]",
            "vfma.f32 q1, q2, {t}",
            // p = P0, then p = p r + P_i (VFMAS: q3 = q3 * q1 + scalar).
            "ldr {t}, [{c}, #60]",
            "vdup.32 q3, {t}",
            "ldr {t}, [{c}, #64]",
            "vfmas.f32 q3, q1, {t}",
            "ldr {t}, [{c}, #68]",
            "vfmas.f32 q3, q1, {t}",
            "ldr {t}, [{c}, #72]",
            "vfmas.f32 q3, q1, {t}",
            "ldr {t}, [{c}, #76]",
            "vfmas.f32 q3, q1, {t}",
            "ldr {t}, [{c}, #80]",
            "vfmas.f32 q3, q1, {t}",
            // p r^2 + (r + 1)
            "vmul.f32 q0, q1, q1",
            "ldr {t}, [{c}, #84]",
            "vadd.f32 q1, q1, {t}",
            "vfma.f32 q1, q3, q0",
            // 2^n in the exponent bits: (int(n) + 127) << 23.
            "vcvt.s32.f32 q2, q2",
            "movs {t}, #127",
            "vadd.i32 q2, q2, {t}",
            "vshl.i32 q2, q2, #23",
            "vmul.f32 q1, q1, q2",
            "vstrw.32 q1, [{o}]",
            x = in(reg) x.as_ptr(),
            c = in(reg) EXP_CONSTANTS.0.as_ptr(),
            o = in(reg) out.as_mut_ptr(),
            t = out(reg) _,
            out("d0") _, out("d1") _, out("d2") _, out("d3") _,
            out("d4") _, out("d5") _, out("d6") _, out("d7") _,
            options(nostack),
        );
    }
    // Outside [lo, hi]: 0 below, infinity above; NaN stays NaN (as the scalar twin).
    core::array::from_fn(|i| {
        let v = x[i];
        if v.is_nan() {
            v
        } else if v < exp::EXP_LO {
            0.0
        } else if v > exp::EXP_HI {
            f32::INFINITY
        } else {
            out[i]
        }
    })
}

/// `v[i] = exp(v[i] - shift)`, returning the sum of the results (`exp.rs`'s
/// `exp_shifted` on Helium: each value through the same four-lane code, a tail through a
/// padded copy, so none depends on where in the slice it sits; the sum in order).
///
/// # Safety
/// MVE with floating point is available (`arm_mve`).
pub(crate) unsafe fn exp_shifted(v: &mut [f32], shift: f32) -> f32 {
    let mut sum = 0.0;
    for c in v.chunks_mut(4) {
        let mut x = [0f32; 4];
        for (d, s) in x.iter_mut().zip(c.iter()) {
            *d = *s - shift;
        }
        let y = exp_lanes(x);
        for (d, s) in c.iter_mut().zip(y) {
            *d = s;
            sum += s;
        }
    }
    sum
}

/// Whether every value is finite, eight a turn: a value is finite exactly when its bits
/// shifted left by one (the sign dropped) are below `0xFF00_0000` (an all-ones exponent), so the
/// unsigned maximum of those over the slice decides (`VSHL`, `VMAX.U32`, one `VMAXV` at the
/// end); the rest in Rust.
///
/// # Safety
/// MVE is available (`arm_mve`).
pub(crate) unsafe fn all_finite(v: &[f32]) -> bool {
    let n8 = v.len() / 8;
    let mut top = 0u32;
    if n8 > 0 {
        // SAFETY: the pointer advances 32 bytes a turn for `n8` turns, inside `v`; writes its
        // operands, q0-q2, `lr` and the flags; no stack, no memory written.
        unsafe {
            asm!(
                "vmov.i32 q2, #0",
                "dls lr, {n}",
                "2:",
                "vldrw.u32 q0, [{p}], #16",
                "vldrw.u32 q1, [{p}], #16",
                "vshl.i32 q0, q0, #1",
                "vshl.i32 q1, q1, #1",
                "vmax.u32 q2, q2, q0",
                "vmax.u32 q2, q2, q1",
                "le lr, 2b",
                "vmaxv.u32 {top}, q2",
                n = in(reg) n8,
                p = inout(reg) v.as_ptr() => _,
                top = inout(reg) top,
                out("lr") _,
                out("d0") _, out("d1") _, out("d2") _, out("d3") _,
                out("d4") _, out("d5") _,
                options(readonly, nostack),
            );
        }
    }
    top < 0xFF00_0000 && v[8 * n8..].iter().all(|x| x.is_finite())
}

/// The GRU's gates: `1 / (1 + exp(-x))`, the `exp` four lanes at a time, the rest lane by lane
/// (MVE has no divide), as `exp.rs`'s `sigmoid` does per value.
///
/// # Safety
/// MVE is available (`arm_mve`).
pub(crate) unsafe fn sigmoid_in_place(v: &mut [f32]) {
    for c in v.chunks_mut(4) {
        let mut x = [0f32; 4];
        for (d, s) in x.iter_mut().zip(c.iter()) {
            *d = -*s;
        }
        for (d, e) in c.iter_mut().zip(exp_lanes(x)) {
            *d = 1.0 / (1.0 + e);
        }
    }
}

/// The GRU's candidate state: `exp.rs`'s `tanh` (its Taylor series below 1/8, else
/// `1 - 2 / (exp(2|x|) + 1)` with the sign restored), the `exp` four lanes at a time.
///
/// # Safety
/// MVE is available (`arm_mve`).
pub(crate) unsafe fn tanh_in_place(v: &mut [f32]) {
    for c in v.chunks_mut(4) {
        let mut x = [0f32; 4];
        for (d, s) in x.iter_mut().zip(c.iter()) {
            *d = 2.0 * s.abs();
        }
        for (d, e) in c.iter_mut().zip(exp_lanes(x)) {
            let x = *d;
            *d = if x.abs() < exp::TANH_SMALL {
                exp::tanh(x)
            } else {
                let t = 1.0 - 2.0 / (e + 1.0);
                if x < 0.0 {
                    -t
                } else {
                    t
                }
            };
        }
    }
}
