//! The Cortex-M kernels: the FPU's f16 widening, which the portable kernels use where
//! `build.rs` sets `arm_f16_convert`, and the int8 GEMVs on the DSP extension and on Helium
//! (MVE), each a type in `int8.rs` and a line in `table.rs` (see the recipe in `super`); and
//! the attention's f32 loops on Helium (`attention.rs`: scores, pooling, the softmax's `exp`).

#[cfg(arm_mve)]
pub(crate) mod attention;
#[cfg(arm_f16_convert)]
pub(crate) mod f16_widen;
#[cfg(arm_dsp)]
pub(crate) mod int8;
