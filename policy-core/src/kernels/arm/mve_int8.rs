//! The int8 GEMV on Helium (Armv8.1-M's vector extension: the Cortex-M55, M85): `x`
//! quantised once per call to 15-bit integers (`int16_activations.rs`, the same integers as
//! the DSP kernel's), then per eight columns of a row one `VLDRB.S16` (eight int8 weights
//! widened to eight int16 lanes) and one `VMLADAVA.S16` (the eight products summed into a
//! 32-bit accumulator) against one `VLDRH` of `x` shared by four rows, in a low-overhead
//! loop (`DLS` / `LE`: no compare, no branch per turn).
//!
//! Per 16 columns of 4 rows: 2 `VLDRH`, 8 `VLDRB`, 8 `VMLADAVA` and the `LE`: 19 instructions
//! for 64 multiply-adds, 3.4 per instruction. (With int8 activations `VMLADAVA.S8` would take
//! 16 lanes at once; 15-bit ones keep the rounding of `x` 128 times below the weights' and the
//! sums equal to the DSP kernel's, so one host replay fits both cores.)
//!
//! Register constraints the encodings set: the widening `VLDRB` takes its base in r0-r7 (of
//! which r6 and r7 are LLVM's), `VMLADAVA`'s accumulator is an even register: the operands
//! are pinned accordingly.

use core::arch::asm;

use crate::kernels::gemv::RowKernel;
use crate::kernels::int16_activations::{self as act, Activations};
use crate::kernels::matrix::Matrix;

/// The int8 GEMV on Helium.
pub(crate) struct I8Mve;

/// Columns per loop turn.
const BLOCK: usize = 16;

impl RowKernel<i8> for I8Mve {
    const BLOCK: usize = BLOCK;
    const STREAMED: bool = true;
    type X<'x> = Activations<'x>;

    unsafe fn with_x<R>(
        m: &Matrix<'_, i8>,
        x: &[f32],
        _: usize,
        f: impl FnOnce(&Activations<'_>) -> R,
    ) -> R {
        act::with_quantised(&x[..m.cols], |_| {}, f)
    }

    unsafe fn rows<const N: usize>(
        m: &Matrix<'_, i8>,
        main: usize,
        first: usize,
        stride: usize,
        x: &Activations<'_>,
    ) -> [f32; N] {
        // SAFETY: the caller's contract is `int_rows`'s; `sums4` needs only MVE, which this
        // kernel's target has.
        unsafe { act::int_rows(m, main, first, stride, x, sums4, act::dot) }
    }
}

/// Eight columns of the four rows: one `VLDRH` of `x`, then per row a widening `VLDRB` and a
/// `VMLADAVA` (alternating two vector registers, so a load overlaps the previous product).
macro_rules! eight {
    () => {
        concat!(
            "vldrh.s16 q0, [r12], #16\n",
            "vldrb.s16 q1, [r1], #8\n",
            "vmladava.s16 r2, q1, q0\n",
            "vldrb.s16 q2, [r3], #8\n",
            "vmladava.s16 r4, q2, q0\n",
            "vldrb.s16 q1, [r5], #8\n",
            "vmladava.s16 r8, q1, q0\n",
            "vldrb.s16 q2, [r0], #8\n",
            "vmladava.s16 r10, q2, q0\n",
        )
    };
}

/// The 32-bit sums of `len` columns of the four rows at `rows` against `q`.
///
/// # Safety
/// The four rows' `len` bytes and `q`'s `len` values are readable; `len` is a positive
/// multiple of 16, at most `CHUNK` (so no sum wraps).
unsafe fn sums4(rows: [*const i8; 4], q: *const i16, len: usize) -> [i32; 4] {
    let (mut a0, mut a1, mut a2, mut a3) = (0i32, 0i32, 0i32, 0i32);
    // SAFETY: every load is inside the four rows' `len` bytes and `q`'s `len` values: each
    // pointer advances 8 (weights) or 16 (`x`, two bytes a value) bytes per 8 columns for
    // `len / 16` turns of two. Vector loads need only element alignment (bytes; `q`'s
    // halfwords). The asm touches no stack and writes only its operands, the clobbered vector
    // registers (q0-q2: d0-d5), `lr` (the loop counter) and the flags.
    unsafe {
        asm!(
            "dls lr, {n}",
            "2:",
            eight!(),
            eight!(),
            "le lr, 2b",
            n = in(reg) len / BLOCK,
            inout("r2") a0,
            inout("r4") a1,
            inout("r8") a2,
            inout("r10") a3,
            inout("r1") rows[0] => _,
            inout("r3") rows[1] => _,
            inout("r5") rows[2] => _,
            inout("r0") rows[3] => _,
            inout("r12") q => _,
            out("lr") _,
            out("d0") _,
            out("d1") _,
            out("d2") _,
            out("d3") _,
            out("d4") _,
            out("d5") _,
            options(readonly, nostack),
        );
    }
    [a0, a1, a2, a3]
}
