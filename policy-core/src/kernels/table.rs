//! The kernel table, ggml's per-type `vec_dot` table: for each operation (and weight type),
//! the kernels written for it, best first, and the portable twin last. A call runs the first
//! kernel whose [`Target`] this machine has; [`backend`] reports the same choice, so what it
//! says is what runs.
//!
//! Adding a kernel is one line in its operation's list (see the recipe in `super`).

use half::f16;

#[cfg(target_arch = "aarch64")]
use super::aarch64;
#[cfg(any(arm_dsp, arm_mve))]
use super::arm;
use super::attention::{scores, Pool};
use super::exp;
use super::gemm::gemm;
#[cfg(any(arm_dsp, target_arch = "aarch64"))]
use super::gemm::gemm_by_rows;
use super::gemv::gemv;
use super::matrix::{Matrix, Weight};
use super::portable::{self, Portable};
use super::target::Target;
#[cfg(target_arch = "x86_64")]
use super::x86;

/// One kernel of an operation: the target it is written for, and its entry point.
pub(crate) struct Kernel<F> {
    pub target: Target,
    /// Sound to call wherever `target` is available.
    pub run: F,
}

/// An operation's kernels: the fast ones best first, then the portable twin.
pub(crate) struct Table<F: 'static> {
    pub fast: &'static [Kernel<F>],
    pub portable: F,
}

impl<F: Copy> Table<F> {
    /// The kernel this machine runs: the first fast one whose target it has, else portable.
    #[inline]
    pub fn pick(&self) -> (Target, F) {
        self.fast
            .iter()
            .find(|k| k.target.available())
            .map_or((Target::Portable, self.portable), |k| (k.target, k.run))
    }

    /// Every kernel this machine can run, the portable twin last: what the tests compare.
    #[cfg(test)]
    pub fn runnable(&self) -> std::vec::Vec<(Target, F)> {
        let fast = self.fast.iter().filter(|k| k.target.available());
        fast.map(|k| (k.target, k.run))
            .chain([(Target::Portable, self.portable)])
            .collect()
    }
}

/// `y = finish(W x)` (see [`gemv`]).
pub(crate) type GemvFn<W> = unsafe fn(&Matrix<'_, W>, &[f32], &[f32], &mut [f32]);
/// `y[v * ldy + r] = finish(W_r . x_v)` for `n` vectors (see [`gemm`]).
pub(crate) type GemmFn<W> = unsafe fn(&Matrix<'_, W>, &[f32], usize, &[f32], &mut [f32], usize);

/// `sum_i a[i] b[i]` over slices of one length.
pub(crate) type DotFn = unsafe fn(&[f32], &[f32]) -> f32;
/// `out[i * n + j] = a_i . b_j` for `k`-long rows.
pub(crate) type ScoresFn = unsafe fn(&[f32], &[f32], usize, &mut [f32]);
/// Little-endian f16 bytes to f32, `src` exactly twice as long as `dst`.
pub(crate) type ConvertFn = unsafe fn(&[u8], &mut [f32]);

/// The matrix products' kernels of one weight type.
pub(crate) trait Tables: Weight {
    const GEMV: Table<GemvFn<Self>>;
    const GEMM: Table<GemmFn<Self>>;
}

impl Tables for f16 {
    const GEMV: Table<GemvFn<f16>> = Table {
        fast: &[
            #[cfg(target_arch = "x86_64")]
            Kernel {
                target: Target::Avx2,
                run: gemv::<f16, x86::f16_gemv::F16Avx2>,
            },
            #[cfg(target_arch = "aarch64")]
            Kernel {
                target: Target::Neon,
                run: gemv::<f16, aarch64::f16_gemv::F16Neon>,
            },
        ],
        portable: gemv::<f16, Portable>,
    };
    const GEMM: Table<GemmFn<f16>> = Table {
        fast: &[
            #[cfg(target_arch = "x86_64")]
            Kernel {
                target: Target::Avx2,
                run: gemm::<f16, x86::f16_gemm::F16Avx2>,
            },
            #[cfg(target_arch = "aarch64")]
            Kernel {
                target: Target::Neon,
                run: gemm::<f16, aarch64::f16_gemv::F16Neon>,
            },
        ],
        portable: gemm::<f16, Portable>,
    };
}

impl Tables for f32 {
    const GEMV: Table<GemvFn<f32>> = Table {
        fast: &[
            #[cfg(target_arch = "x86_64")]
            Kernel {
                target: Target::Avx2,
                run: gemv::<f32, x86::f32_products::F32Avx2>,
            },
            #[cfg(target_arch = "aarch64")]
            Kernel {
                target: Target::Neon,
                run: gemv::<f32, aarch64::f32_products::F32Neon>,
            },
        ],
        portable: gemv::<f32, Portable>,
    };
    const GEMM: Table<GemmFn<f32>> = Table {
        fast: &[
            #[cfg(target_arch = "x86_64")]
            Kernel {
                target: Target::Avx2,
                run: gemm::<f32, x86::f32_products::F32Avx2>,
            },
            #[cfg(target_arch = "aarch64")]
            Kernel {
                target: Target::Neon,
                run: gemm::<f32, aarch64::f32_products::F32Neon>,
            },
        ],
        portable: gemm::<f32, Portable>,
    };
}

impl Tables for i8 {
    const GEMV: Table<GemvFn<i8>> = Table {
        fast: &[
            #[cfg(arm_mve)]
            Kernel {
                target: Target::ArmMve,
                run: gemv::<i8, arm::mve_int8::I8Mve>,
            },
            #[cfg(arm_dsp)]
            Kernel {
                target: Target::ArmDsp,
                run: gemv::<i8, arm::dsp_int8::I8Dsp>,
            },
            #[cfg(target_arch = "x86_64")]
            Kernel {
                target: Target::Avx512,
                run: gemv::<i8, x86::int8::I8<x86::int8::Avx512>>,
            },
            #[cfg(target_arch = "x86_64")]
            Kernel {
                target: Target::Avx2,
                run: gemv::<i8, x86::int8::I8<x86::int8::Avx2>>,
            },
            #[cfg(target_arch = "aarch64")]
            Kernel {
                target: Target::NeonDotprod,
                run: gemv::<i8, aarch64::int8::I8Dotprod>,
            },
            #[cfg(target_arch = "aarch64")]
            Kernel {
                target: Target::Neon,
                run: gemv::<i8, aarch64::int8::I8Neon>,
            },
        ],
        portable: gemv::<i8, Portable>,
    };
    const GEMM: Table<GemmFn<i8>> = Table {
        fast: &[
            #[cfg(arm_mve)]
            Kernel {
                target: Target::ArmMve,
                run: gemm_by_rows::<i8, arm::mve_int8::I8Mve>,
            },
            #[cfg(arm_dsp)]
            Kernel {
                target: Target::ArmDsp,
                run: gemm_by_rows::<i8, arm::dsp_int8::I8Dsp>,
            },
            #[cfg(target_arch = "x86_64")]
            Kernel {
                target: Target::Avx2,
                run: gemm::<i8, x86::int8::I8Avx2Tile>,
            },
            #[cfg(target_arch = "aarch64")]
            Kernel {
                target: Target::NeonDotprod,
                run: gemm_by_rows::<i8, aarch64::int8::I8Dotprod>,
            },
            #[cfg(target_arch = "aarch64")]
            Kernel {
                target: Target::Neon,
                run: gemm_by_rows::<i8, aarch64::int8::I8Neon>,
            },
        ],
        portable: gemm::<i8, Portable>,
    };
}

/// `sum_i a[i] b[i]` over slices of one length.
pub(crate) static DOT_F32: Table<DotFn> = Table {
    fast: &[
        #[cfg(target_arch = "x86_64")]
        Kernel {
            target: Target::Avx2,
            run: x86::f32_products::dot,
        },
        #[cfg(target_arch = "aarch64")]
        Kernel {
            target: Target::Neon,
            run: aarch64::f32_products::dot,
        },
    ],
    portable: portable::dot_f32,
};

/// Attention scores (see [`scores`]).
pub(crate) static SCORES: Table<ScoresFn> = Table {
    fast: &[
        #[cfg(target_arch = "x86_64")]
        Kernel {
            target: Target::Avx2,
            run: x86::attention::scores,
        },
    ],
    portable: scores::<Portable>,
};

/// The online softmax's pooling (see [`Pool`]).
pub(crate) static POOL: Table<Pool> = Table {
    fast: &[
        #[cfg(target_arch = "x86_64")]
        Kernel {
            target: Target::Avx2,
            run: x86::attention::pool,
        },
    ],
    portable: portable::pool,
};

/// The pooling's token-by-token reference, `y = s * y + a * x` (tests only).
#[cfg(test)]
#[allow(clippy::type_complexity)]
pub(crate) static SCALE_ADD: Table<unsafe fn(&mut [f32], f32, f32, &[f32])> = Table {
    fast: &[
        #[cfg(target_arch = "x86_64")]
        Kernel {
            target: Target::Avx2,
            run: x86::vector::scale_add,
        },
    ],
    portable: portable::scale_add,
};

/// Little-endian f16 bytes to f32, `src` exactly twice as long as `dst`.
pub(crate) static F16_TO_F32: Table<ConvertFn> = Table {
    fast: &[
        #[cfg(target_arch = "x86_64")]
        Kernel {
            target: Target::Avx2,
            run: x86::vector::f16_le_to_f32,
        },
        #[cfg(all(target_arch = "aarch64", target_endian = "little"))]
        Kernel {
            target: Target::Neon,
            run: aarch64::vector::f16_le_to_f32,
        },
    ],
    portable: portable::f16_le_to_f32,
};

/// Whether every value is finite.
pub(crate) static ALL_FINITE: Table<unsafe fn(&[f32]) -> bool> = Table {
    fast: &[
        #[cfg(target_arch = "x86_64")]
        Kernel {
            target: Target::Avx2,
            run: x86::vector::all_finite,
        },
    ],
    portable: portable::all_finite,
};

/// The XOR of the `READ_STREAMS` parts of `part` bytes (a multiple of 64) that start `bytes`.
pub(crate) static XOR_PARTS: Table<unsafe fn(&[u8], usize) -> u64> = Table {
    fast: &[
        #[cfg(target_arch = "x86_64")]
        Kernel {
            target: Target::Avx2,
            run: x86::vector::xor_parts,
        },
    ],
    portable: portable::xor_parts,
};

/// `v[i] = exp(v[i] - shift)`, returning the sum.
pub(crate) static EXP_SHIFTED: Table<unsafe fn(&mut [f32], f32) -> f32> = Table {
    fast: &[
        #[cfg(target_arch = "x86_64")]
        Kernel {
            target: Target::Avx2,
            run: exp::avx2::exp_shifted,
        },
    ],
    portable: exp::exp_shifted,
};

/// The GRU's gates.
pub(crate) static SIGMOID: Table<unsafe fn(&mut [f32])> = Table {
    fast: &[
        #[cfg(target_arch = "x86_64")]
        Kernel {
            target: Target::Avx2,
            run: exp::avx2::sigmoid_in_place,
        },
    ],
    portable: exp::sigmoid_in_place,
};

/// The GRU's candidate state and the MLPs' activation.
pub(crate) static TANH: Table<unsafe fn(&mut [f32])> = Table {
    fast: &[
        #[cfg(target_arch = "x86_64")]
        Kernel {
            target: Target::Avx2,
            run: exp::avx2::tanh_in_place,
        },
    ],
    portable: exp::tanh_in_place,
};

/// Whether `target`'s int8 kernels quantise `x` to 15-bit integers (`int16_activations.rs`):
/// their outputs are then the portable integer twin's bits, not within float rounding of the
/// f32 portable kernel, and the tests hold them to that (`int8_check.rs`).
#[cfg(any(test, all(feature = "bench", arm_dsp)))]
pub(crate) fn quantises_x(target: Target) -> bool {
    matches!(
        target,
        Target::ArmDsp | Target::ArmMve | Target::Neon | Target::NeonDotprod
    )
}

/// Which target runs a matrix product, per weight type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PerDtype {
    pub f16: Target,
    pub f32: Target,
    pub int8: Target,
}

impl PerDtype {
    fn of(f16: Target, f32: Target, int8: Target) -> Self {
        PerDtype { f16, f32, int8 }
    }
}

/// What runs each operation on this machine: the kernel the table picks, which is the one
/// every call of that operation runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Backend {
    pub gemv: PerDtype,
    pub gemm: PerDtype,
    pub dot_f32: Target,
    pub scores: Target,
    pub pool: Target,
    pub f16_to_f32: Target,
    pub all_finite: Target,
    pub read: Target,
    /// exp, sigmoid and tanh.
    pub activations: Target,
}

/// The kernels this machine runs.
pub fn backend() -> Backend {
    Backend {
        gemv: PerDtype::of(f16::GEMV.pick().0, f32::GEMV.pick().0, i8::GEMV.pick().0),
        gemm: PerDtype::of(f16::GEMM.pick().0, f32::GEMM.pick().0, i8::GEMM.pick().0),
        dot_f32: DOT_F32.pick().0,
        scores: SCORES.pick().0,
        pool: POOL.pick().0,
        f16_to_f32: F16_TO_F32.pick().0,
        all_finite: ALL_FINITE.pick().0,
        read: XOR_PARTS.pick().0,
        activations: EXP_SHIFTED.pick().0,
    }
}

impl core::fmt::Display for PerDtype {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "f16 {}, f32 {}, int8 {}", self.f16, self.f32, self.int8)
    }
}

impl core::fmt::Display for Backend {
    /// `gemv f16 avx2, f32 avx2, int8 avx512; gemm ...; scores avx2; ...`
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "gemv {}; gemm {}; dot {}; scores {}; pool {}; f16->f32 {}; finite {}; read {}; exp {}",
            self.gemv,
            self.gemm,
            self.dot_f32,
            self.scores,
            self.pool,
            self.f16_to_f32,
            self.all_finite,
            self.read,
            self.activations
        )
    }
}
