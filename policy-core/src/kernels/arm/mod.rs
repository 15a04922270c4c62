//! The Cortex-M kernels. Today only the FPU's f16 widening, which the portable kernels use
//! where `build.rs` sets `arm_f16_convert`; the DSP-extension and Helium int8 GEMVs go here,
//! one file each (see the recipe in `super`).

#[cfg(arm_f16_convert)]
pub(crate) mod f16_widen;
