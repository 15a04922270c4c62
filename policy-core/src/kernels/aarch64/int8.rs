//! The int8 GEMVs on AArch64, over `x` quantised once per call to 15-bit integers
//! (`int16_activations.rs`, the Cortex-M kernels' scheme): every row's sum is an exact integer,
//! so both kernels give the bits of the portable integer twin (`Int16Portable`), of each
//! other, and of the Cortex-M7 / M55 kernels on the same vector: the host and the controller
//! compute the same int8 products.
//!
//! - **`SDOT`** (the dot-product extension, `Target::NeonDotprod`: Cortex-A55/A76/A78 and
//!   later) multiplies sixteen int8 pairs into four 32-bit lanes per instruction, int8 by
//!   int8 only. A 15-bit activation `q` is therefore split into two int8 planes, `q = 256 h +
//!   l` with `l` its low byte (signed) and `|h| <= 64`: per 16 columns of a row one load and
//!   two `SDOT`s, `256 sum w h + sum w l` formed at the end. `x` is laid out per block of 16
//!   columns as 16 low bytes then 16 high bytes (in the 32 bytes the block's 16 values held),
//!   so one load of each plane serves the four rows streamed at once.
//! - **`SMLAL`** (baseline Advanced SIMD, `Target::Neon`: the Cortex-A53/A72 class): the
//!   weights sign-extended to 16 bits (`SXTL`), four widening multiply-adds of 16 x 16 into
//!   32-bit lanes per 16 columns.
//!
//! Per 16 columns of a row: `SDOT` 1 load + 2 instructions, `SMLAL` 1 load + 6. A 32-bit lane
//! sums at most `CHUNK / 4` products (`SDOT`, each `|w h| <= 2^13`, `|w l| <= 2^14`) or
//! `CHUNK / 8` (`SMLAL`, `|w q| < 2^21`): none wraps, and the four rows' chunks are widened
//! to 64 bits by `Int16`.

use core::arch::aarch64::*;
use core::arch::asm;

use crate::kernels::int16_activations::{Int16, IntSums};

/// Columns per loop turn of both kernels.
const BLOCK: usize = 16;

/// The int8 GEMV with `SDOT`.
pub(crate) type I8Dotprod = Int16<Sdot>;

/// The int8 GEMV with `SMLAL`.
pub(crate) type I8Neon = Int16<Smlal>;

/// `SDOT`'s inner loop, over `x` split into planes.
pub(crate) struct Sdot;

/// `SMLAL`'s inner loop.
pub(crate) struct Smlal;

impl IntSums for Sdot {
    const BLOCK: usize = BLOCK;

    fn arrange(q: &mut [i16]) {
        split_planes(q)
    }

    #[target_feature(enable = "neon,dotprod")]
    unsafe fn sums4(rows: [*const i8; 4], q: *const i16, len: usize) -> [i32; 4] {
        let qb = q as *const i8;
        let mut lo = [vdupq_n_s32(0); 4];
        let mut hi = [vdupq_n_s32(0); 4];
        let mut c = 0;
        // SAFETY: every load ends at or before `len` weights of a row or `len` values (2 bytes
        // each) of `q` (the caller's contract); `LD1` of bytes needs no alignment.
        unsafe {
            while c < len {
                let (l, h) = (vld1q_s8(qb.add(2 * c)), vld1q_s8(qb.add(2 * c + BLOCK)));
                for k in 0..4 {
                    let w = vld1q_s8(rows[k].add(c));
                    lo[k] = sdot(lo[k], w, l);
                    hi[k] = sdot(hi[k], w, h);
                }
                c += BLOCK;
            }
        }
        // The true sum fits in 32 bits (`CHUNK`), so wrapping arithmetic gives it exactly.
        core::array::from_fn(|k| {
            vaddvq_s32(hi[k])
                .wrapping_mul(256)
                .wrapping_add(vaddvq_s32(lo[k]))
        })
    }

    fn leftover(w: &[i8], q: &[i16]) -> i64 {
        planes_dot(w, q)
    }
}

impl IntSums for Smlal {
    const BLOCK: usize = BLOCK;

    #[target_feature(enable = "neon")]
    unsafe fn sums4(rows: [*const i8; 4], q: *const i16, len: usize) -> [i32; 4] {
        let mut acc = [[vdupq_n_s32(0); 2]; 4];
        let mut c = 0;
        // SAFETY: every load ends at or before `len` weights of a row or `len` values of `q`
        // (the caller's contract); `q` is `i16`-aligned (a `QuantisedX`).
        unsafe {
            while c < len {
                let (x0, x1) = (vld1q_s16(q.add(c)), vld1q_s16(q.add(c + 8)));
                for (k, a) in acc.iter_mut().enumerate() {
                    let w = vld1q_s8(rows[k].add(c));
                    let (w0, w1) = (vmovl_s8(vget_low_s8(w)), vmovl_high_s8(w));
                    a[0] = vmlal_s16(a[0], vget_low_s16(w0), vget_low_s16(x0));
                    a[1] = vmlal_high_s16(a[1], w0, x0);
                    a[0] = vmlal_s16(a[0], vget_low_s16(w1), vget_low_s16(x1));
                    a[1] = vmlal_high_s16(a[1], w1, x1);
                }
                c += BLOCK;
            }
        }
        core::array::from_fn(|k| vaddvq_s32(vaddq_s32(acc[k][0], acc[k][1])))
    }
}

/// `q`'s low byte (signed) and the rest: `q = 256 h + l`, both in int8 for `|q| <= LEVELS`.
fn split(q: i16) -> (i8, i8) {
    let l = q as i8;
    (((q - i16::from(l)) >> 8) as i8, l)
}

/// Rewrites each block of 16 values (32 bytes) of `q` as its 16 low bytes then 16 high ones.
fn split_planes(q: &mut [i16]) {
    for block in q.chunks_exact_mut(BLOCK) {
        let mut bytes = [0u8; 2 * BLOCK];
        for (i, v) in block.iter().enumerate() {
            let (h, l) = split(*v);
            bytes[i] = l as u8;
            bytes[BLOCK + i] = h as u8;
        }
        for (v, b) in block.iter_mut().zip(bytes.chunks_exact(2)) {
            *v = i16::from_ne_bytes([b[0], b[1]]);
        }
    }
}

/// `sum w[c] q[c]` with `q` split into planes as [`split_planes`] lays them out (a whole
/// number of blocks): the rows not in a group of four.
fn planes_dot(w: &[i8], q: &[i16]) -> i64 {
    let mut sum = 0i64;
    for (w, block) in w.chunks_exact(BLOCK).zip(q.chunks_exact(BLOCK)) {
        let mut bytes = [0u8; 2 * BLOCK];
        for (b, v) in bytes.chunks_exact_mut(2).zip(block) {
            b.copy_from_slice(&v.to_ne_bytes());
        }
        for (i, wi) in w.iter().enumerate() {
            let v = 256 * i64::from(bytes[BLOCK + i] as i8) + i64::from(bytes[i] as i8);
            sum += i64::from(*wi) * v;
        }
    }
    sum
}

/// `acc + ` the four-way dot products of `w` and `x`'s int8 lanes (`SDOT`).
///
/// # Safety
/// NEON and the dot-product extension are available.
#[inline]
#[target_feature(enable = "neon,dotprod")]
fn sdot(acc: int32x4_t, w: int8x16_t, x: int8x16_t) -> int32x4_t {
    let mut acc = acc;
    // SAFETY: one register-to-register instruction of the dot-product extension (enabled on
    // this function); it touches no memory, stack or flags.
    unsafe {
        asm!(
            "sdot {acc:v}.4s, {w:v}.16b, {x:v}.16b",
            acc = inout(vreg) acc,
            w = in(vreg) w,
            x = in(vreg) x,
            options(pure, nomem, nostack, preserves_flags),
        );
    }
    acc
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::int16_activations as act;

    #[test]
    fn planes_rebuild_every_15_bit_value() {
        for q in -act::LEVELS..=act::LEVELS {
            let (h, l) = split(q as i16);
            assert_eq!(256 * i32::from(h) + i32::from(l), q, "q {q}");
            assert!(h.unsigned_abs() <= 64, "q {q}: high byte {h}");
        }
        let mut q: [i16; 32] = core::array::from_fn(|i| (i as i16 - 16) * 1000);
        let plain = q;
        split_planes(&mut q);
        let w: [i8; 32] = core::array::from_fn(|i| (i as i8).wrapping_mul(37));
        assert_eq!(planes_dot(&w, &q), act::dot(&w, &plain));
    }
}
