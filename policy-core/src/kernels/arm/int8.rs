//! The Cortex-M int8 GEMVs, each an [`IntSums`] (its inner loop over four rows) that
//! [`Int16`] drives over `x` quantised once per call to 15-bit integers
//! (`int16_activations.rs`): the integer sums are exact, so every kernel gives the bits of
//! the portable integer twin (`int16_activations::dot`) on every input, and of each other;
//! the firmware's benchmark checks that on the core. A new one is a type here and a line in
//! `table.rs`.
//!
//! **DSP extension** (`I8Dsp`: the Cortex-M7; also the M55's fallback), CMSIS-NN's scheme:
//! per 32-bit word of a row (four int8 weights) `SXTB16` twice (the even bytes, and the odd
//! ones rotated down, as two int16 each) and two `SMLAD`s (two 16 x 16 products added to a
//! 32-bit accumulator each) against `x` pre-arranged to match: within each group of four
//! columns the middle two swapped, so one `LDRD` gives `(x0, x2)` and `(x1, x3)`. Four rows at
//! once share each `LDRD`; the four rows are addressed from one pointer and the row stride
//! (`[p, -S]`, `[p]`, `[p, S]`, `[p, S, lsl #1]`), so the loop fits the 12 general registers
//! inline assembly may use, and its end is compared against a copy on the stack. Per 16
//! columns of 4 rows: 4 `LDRD`, 16 `LDR`, 32 `SXTB16`, 32 `SMLAD`, 3 for the loop: 87
//! instructions for 64 multiply-adds, 0.74 per instruction (the portable f32 loop: ~0.2).
//!
//! **Helium** (`I8Mve`: Armv8.1-M's vector extension, the Cortex-M55, M85): per eight columns
//! of a row one `VLDRB.S16` (eight int8 weights widened to eight int16 lanes) and one
//! `VMLADAVA.S16` (the eight products summed into a 32-bit accumulator) against one `VLDRH`
//! of `x` shared by four rows, in a low-overhead loop (`DLS` / `LE`: no compare, no branch
//! per turn). Per 16 columns of 4 rows: 2 `VLDRH`, 8 `VLDRB`, 8 `VMLADAVA` and the `LE`: 19
//! instructions for 64 multiply-adds, 3.4 per instruction. (With int8 activations
//! `VMLADAVA.S8` would take 16 lanes at once; 15-bit ones keep the rounding of `x` 128 times
//! below the weights' and the sums equal to the DSP kernel's, so one host replay fits both
//! cores.) Register constraints the encodings set: the widening `VLDRB` takes its base in
//! r0-r7 (of which r6 and r7 are LLVM's), `VMLADAVA`'s accumulator is an even register: the
//! operands are pinned accordingly.

use core::arch::asm;

use crate::kernels::int16_activations::{self as act, Int16, IntSums};

/// Columns per loop turn of both kernels (DSP: four groups of four).
const BLOCK: usize = 16;

/// The int8 GEMV on the DSP extension.
pub(crate) type I8Dsp = Int16<Smlad>;

/// Its inner loop, `SMLAD`.
pub(crate) struct Smlad;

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

impl IntSums for Smlad {
    const BLOCK: usize = BLOCK;

    /// Each group of four as `x0 x2 x1 x3`: what `SXTB16` makes of four weights.
    fn arrange(q: &mut [i16]) {
        for g in q.chunks_exact_mut(4) {
            g.swap(1, 2);
        }
    }

    /// The 32-bit sums of `len` columns of the four equally spaced rows at `rows` against `q`
    /// (the kernel's order).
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

    fn leftover(w: &[i8], q: &[i16]) -> i64 {
        swapped_dot(w, q)
    }
}

/// The int8 GEMV on Helium.
#[cfg(arm_mve)]
pub(crate) type I8Mve = Int16<Vmladava>;

/// Its inner loop, `VMLADAVA`.
#[cfg(arm_mve)]
pub(crate) struct Vmladava;

/// Eight columns of the four rows: one `VLDRH` of `x`, then per row a widening `VLDRB` and a
/// `VMLADAVA` (alternating two vector registers, so a load overlaps the previous product).
#[cfg(arm_mve)]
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

#[cfg(arm_mve)]
impl IntSums for Vmladava {
    const BLOCK: usize = BLOCK;

    /// The 32-bit sums of `len` columns of the four rows at `rows` against `q`.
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
}
