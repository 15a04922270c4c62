//! NEON kernels of the vector operations: f16 bytes to f32 (eight per step, `FCVTL` /
//! `FCVTL2`; exact, NaNs quieted with their payload as `half` makes them, the FPCR's
//! default-NaN mode being off on Linux).

use core::arch::aarch64::*;

use half::f16;

use super::widen;

/// Little-endian f16 bytes to f32 (a little-endian core: the bytes are the lanes' halves).
///
/// # Safety
/// NEON is available.
#[target_feature(enable = "neon")]
pub(crate) unsafe fn f16_le_to_f32(src: &[u8], dst: &mut [f32]) {
    let n = dst.len().min(src.len() / 2);
    let (sp, dp) = (src.as_ptr(), dst.as_mut_ptr());
    let mut i = 0;
    // SAFETY: `n` values fit both slices; every load (16 bytes, byte-aligned `LD1`) and
    // store ends at or before `n` values.
    unsafe {
        while i + 8 <= n {
            let h = vreinterpretq_u16_u8(vld1q_u8(sp.add(2 * i)));
            let [lo, hi] = widen(h);
            vst1q_f32(dp.add(i), lo);
            vst1q_f32(dp.add(i + 4), hi);
            i += 8;
        }
    }
    for (d, s) in dst[i..n].iter_mut().zip(src[2 * i..].chunks_exact(2)) {
        *d = f16::from_le_bytes([s[0], s[1]]).to_f32();
    }
}
