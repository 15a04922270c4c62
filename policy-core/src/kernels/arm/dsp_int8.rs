//! The int8 GEMV on the DSP extension (Cortex-M7; also the M55's fallback), CMSIS-NN's
//! scheme: `x` quantised once per call to 15-bit integers (`int16_activations.rs`), then per
//! 32-bit word of a row (four int8 weights) `SXTB16` twice (the even bytes, and the odd ones
//! rotated down, as two int16 each) and two `SMLAD`s (two 16 x 16 products added to a 32-bit
//! accumulator each) against `x` pre-arranged to match: within each group of four columns the
//! middle two swapped, so one `LDRD` gives `(x0, x2)` and `(x1, x3)`. Four rows at once share
//! each `LDRD`; the four rows are addressed from one pointer and the row stride (`[p, -S]`,
//! `[p]`, `[p, S]`, `[p, S, lsl #1]`), so the loop fits the 12 general registers inline
//! assembly may use, and its end is compared against a copy on the stack.
//!
//! Per 16 columns of 4 rows: 4 `LDRD`, 16 `LDR`, 32 `SXTB16`, 32 `SMLAD`, 3 for the loop: 87
//! instructions for 64 multiply-adds, 0.74 per instruction (the portable f32 loop: ~0.2).
//! The integer sums are exact, so this kernel gives the bits of the portable integer twin
//! (`int16_activations::dot`) on every input; the firmware's benchmark checks that on the core.

use core::arch::asm;

use crate::kernels::gemv::RowKernel;
use crate::kernels::int16_activations::{self as act, Activations};
use crate::kernels::matrix::Matrix;

/// The int8 GEMV on the DSP extension.
pub(crate) struct I8Dsp;

/// Columns per loop turn (four groups of four).
const BLOCK: usize = 16;

impl RowKernel<i8> for I8Dsp {
    const BLOCK: usize = BLOCK;
    const STREAMED: bool = true;
    type X<'x> = Activations<'x>;

    unsafe fn with_x<R>(
        m: &Matrix<'_, i8>,
        x: &[f32],
        main: usize,
        f: impl FnOnce(&Activations<'_>) -> R,
    ) -> R {
        // Each group of four as `x0 x2 x1 x3`: what `SXTB16` makes of four weights.
        let arrange = |q: &mut [i16]| {
            for g in q[..main].chunks_exact_mut(4) {
                g.swap(1, 2);
            }
        };
        act::with_quantised(&x[..m.cols], arrange, f)
    }

    unsafe fn rows<const N: usize>(
        m: &Matrix<'_, i8>,
        main: usize,
        first: usize,
        stride: usize,
        x: &Activations<'_>,
    ) -> [f32; N] {
        // SAFETY: the caller's contract is `int_rows`'s; `sums4` needs only the DSP
        // extension, which this kernel's target has.
        unsafe { act::int_rows(m, main, first, stride, x, sums4, swapped_dot) }
    }
}

/// `sum w[c] x[c]` with `q` holding `x` in the kernel's order (each group of four swapped).
fn swapped_dot(w: &[i8], q: &[i16]) -> i64 {
    w.chunks_exact(4)
        .zip(q.chunks_exact(4))
        .map(|(w, q)| act::dot(&[w[0], w[2], w[1], w[3]], q))
        .sum()
}

/// Four columns of the four rows: one `LDRD` of `x`, then per row one `LDR` of its weights,
/// two `SXTB16` and two `SMLAD`; row 1's load advances the pointer.
macro_rules! group {
    () => {
        concat!(
            "ldrd {xa}, {xb}, [{xp}], #8\n",
            "ldr {w}, [{p}, {ns}]\n",
            "sxtb16 {t}, {w}\n",
            "smlad {a0}, {t}, {xa}, {a0}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {a0}, {w}, {xb}, {a0}\n",
            "ldr {w}, [{p}, {s}]\n",
            "sxtb16 {t}, {w}\n",
            "smlad {a2}, {t}, {xa}, {a2}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {a2}, {w}, {xb}, {a2}\n",
            "ldr {w}, [{p}, {s}, lsl #1]\n",
            "sxtb16 {t}, {w}\n",
            "smlad {a3}, {t}, {xa}, {a3}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {a3}, {w}, {xb}, {a3}\n",
            "ldr {w}, [{p}], #4\n",
            "sxtb16 {t}, {w}\n",
            "smlad {a1}, {t}, {xa}, {a1}\n",
            "sxtb16 {w}, {w}, ror #8\n",
            "smlad {a1}, {w}, {xb}, {a1}\n",
        )
    };
}

/// The 32-bit sums of `len` columns of the four equally spaced rows at `rows` against `q`
/// (the kernel's order).
///
/// # Safety
/// The four rows' `len` bytes and `q`'s `len` values are readable, the rows equally spaced
/// (as `int_rows` lists them); `q` is 4-byte aligned at every group (it starts a
/// `QuantisedX` plus a multiple of 16 values); `len` is a positive multiple of 16, at most
/// `CHUNK` (so no sum wraps).
unsafe fn sums4(rows: [*const i8; 4], q: *const i16, len: usize) -> [i32; 4] {
    let (mut a0, mut a1, mut a2, mut a3) = (0i32, 0i32, 0i32, 0i32);
    let stride = (rows[1] as isize).wrapping_sub(rows[0] as isize);
    // SAFETY: every load is inside the four rows' `len` bytes (`LDR`, unaligned word loads,
    // which Armv7-M allows in normal memory) and `q`'s `len` values (`LDRD`, aligned as the
    // caller promised), each pointer advancing exactly `len` (4 bytes of weights, 8 of `x`,
    // per group) until `x` reaches `end`. The asm pushes one word and pops it before it
    // returns (no `nostack`); it writes only its operands and the flags.
    unsafe {
        let end = q.add(len);
        asm!(
            "push {{{t}}}",
            "2:",
            group!(),
            group!(),
            group!(),
            group!(),
            "ldr {t}, [sp]",
            "cmp {xp}, {t}",
            "bne 2b",
            "add sp, sp, #4",
            a0 = inout(reg) a0,
            a1 = inout(reg) a1,
            a2 = inout(reg) a2,
            a3 = inout(reg) a3,
            p = inout(reg) rows[1] => _,
            s = in(reg) stride,
            ns = in(reg) -stride,
            xp = inout(reg) q => _,
            xa = out(reg) _,
            xb = out(reg) _,
            w = out(reg) _,
            t = inout(reg) end => _,
            options(readonly),
        );
    }
    [a0, a1, a2, a3]
}
