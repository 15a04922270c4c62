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
use super::gemm::{gemm, ByRows, TileKernel, Tiled};
use super::gemv::{gemv, Dots, RowKernel};
use super::int16_activations::Int16Portable;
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
/// `dst = src` over the common length.
pub(crate) type CopyFn = unsafe fn(&mut [f32], &[f32]);
/// Little-endian f16 bytes to f32, `src` exactly twice as long as `dst`.
pub(crate) type ConvertFn = unsafe fn(&[u8], &mut [f32]);

/// One weight type's matrix products on one target: its GEMV, and its GEMM where it has one.
#[derive(Clone, Copy)]
pub(crate) struct Products<W: 'static> {
    pub gemv: GemvFn<W>,
    /// `None`: the GEMM is the next listed kernel's that has one.
    pub gemm: Option<GemmFn<W>>,
}

impl<W: Weight> Products<W> {
    /// The GEMV through the row kernel `G`, the GEMM through the tile kernel `T`.
    pub const fn new<G: RowKernel<W>, T: TileKernel<W>>() -> Self {
        Products {
            gemv: gemv::<W, G>,
            gemm: Some(gemm::<W, Tiled<T>>),
        }
    }

    /// Both through `K`, a row and a tile kernel.
    pub const fn tiled<K: RowKernel<W> + TileKernel<W>>() -> Self {
        Self::new::<K, K>()
    }

    /// The GEMV only (a width no tile kernel was written for).
    #[cfg(target_arch = "x86_64")]
    pub const fn gemv_only<G: RowKernel<W>>() -> Self {
        Products {
            gemv: gemv::<W, G>,
            gemm: None,
        }
    }

    /// The GEMV through `G`, the GEMM as one such GEMV per vector: for the kernels that
    /// prepare `x` per call (quantise it, with a scale per vector).
    pub const fn by_rows<G: RowKernel<W>>() -> Self {
        Products {
            gemv: gemv::<W, G>,
            gemm: Some(gemm::<W, ByRows<G>>),
        }
    }
}

/// The matrix products' kernels of one weight type: one line a kernel, best first.
pub(crate) trait Tables: Weight {
    const PRODUCTS: Table<Products<Self>>;
}

/// The portable twin of every weight type's products.
const fn portable<W: Weight>() -> Products<W> {
    Products::tiled::<Dots<Portable>>()
}

/// `W`'s GEMV on this machine: the first runnable kernel's.
#[inline]
pub(crate) fn pick_gemv<W: Tables>() -> (Target, GemvFn<W>) {
    gemv_in(&W::PRODUCTS)
}

/// `W`'s GEMM on this machine: the first runnable kernel's that has one.
#[inline]
pub(crate) fn pick_gemm<W: Tables>() -> (Target, GemmFn<W>) {
    gemm_in(&W::PRODUCTS)
}

/// The GEMV `table` runs on this machine.
#[inline]
pub(crate) fn gemv_in<W: Weight>(table: &Table<Products<W>>) -> (Target, GemvFn<W>) {
    let (target, products) = table.pick();
    (target, products.gemv)
}

/// The GEMM `table` runs on this machine: the first runnable kernel's that has one, else its
/// portable twin's (or, without one, the portable f32-activation GEMM).
#[inline]
pub(crate) fn gemm_in<W: Weight>(table: &Table<Products<W>>) -> (Target, GemmFn<W>) {
    let mut fast = table.fast.iter().filter(|k| k.target.available());
    fast.find_map(|k| Some((k.target, k.run.gemm?))).unwrap_or((
        Target::Portable,
        table.portable.gemm.unwrap_or(portable_gemm::<W>()),
    ))
}

/// The portable twin's GEMM (every weight type's last resort).
pub(crate) fn portable_gemm<W: Weight>() -> GemmFn<W> {
    gemm::<W, Tiled<Dots<Portable>>>
}

/// Every GEMV this machine can run, the portable twin last: what the tests compare.
#[cfg(test)]
pub(crate) fn gemvs<W: Tables>() -> std::vec::Vec<(Target, GemvFn<W>)> {
    gemvs_in(&W::PRODUCTS)
}

/// Every GEMM this machine can run, the portable twin last.
#[cfg(test)]
pub(crate) fn gemms<W: Tables>() -> std::vec::Vec<(Target, GemmFn<W>)> {
    gemms_in(&W::PRODUCTS)
}

/// Every GEMV of `table` this machine can run, the portable twin last.
#[cfg(test)]
pub(crate) fn gemvs_in<W: Weight>(
    table: &Table<Products<W>>,
) -> std::vec::Vec<(Target, GemvFn<W>)> {
    let all = table.runnable().into_iter();
    all.map(|(t, p)| (t, p.gemv)).collect()
}

/// Every GEMM of `table` this machine can run, the portable twin last.
#[cfg(test)]
pub(crate) fn gemms_in<W: Weight>(
    table: &Table<Products<W>>,
) -> std::vec::Vec<(Target, GemmFn<W>)> {
    let all = table.runnable().into_iter();
    all.filter_map(|(t, p)| Some((t, p.gemm?))).collect()
}

impl Tables for f16 {
    const PRODUCTS: Table<Products<f16>> = Table {
        fast: &[
            #[cfg(target_arch = "x86_64")]
            Kernel {
                target: Target::Avx2,
                run: Products::new::<x86::f16_gemv::F16Avx2, x86::f16_gemm::F16Avx2>(),
            },
            #[cfg(target_arch = "aarch64")]
            Kernel {
                target: Target::Neon,
                run: Products::tiled::<aarch64::f16_gemv::F16Neon>(),
            },
        ],
        portable: portable(),
    };
}

impl Tables for f32 {
    const PRODUCTS: Table<Products<f32>> = Table {
        fast: &[
            #[cfg(target_arch = "x86_64")]
            Kernel {
                target: Target::Avx2,
                run: Products::tiled::<Dots<x86::f32_products::F32Avx2>>(),
            },
            #[cfg(target_arch = "aarch64")]
            Kernel {
                target: Target::Neon,
                run: Products::tiled::<Dots<aarch64::f32_products::F32Neon>>(),
            },
        ],
        portable: portable(),
    };
}

/// int8 weights x f32 activations (dtype int8): the products within float rounding of the
/// portable twin on every target. A kernel that quantises `x` does not belong here (it would
/// give a target other bits than the host): on a Cortex-M and on AArch64 an int8 tensor takes
/// the portable f32 products, and a blob that wants the integer kernels says int8q
/// ([`INT8_Q15`]).
impl Tables for i8 {
    const PRODUCTS: Table<Products<i8>> = Table {
        fast: &[
            #[cfg(target_arch = "x86_64")]
            Kernel {
                target: Target::Avx512,
                run: Products::gemv_only::<x86::int8::I8<x86::int8::Avx512>>(),
            },
            #[cfg(target_arch = "x86_64")]
            Kernel {
                target: Target::Avx2,
                run: Products::new::<x86::int8::I8<x86::int8::Avx2>, x86::int8::I8Avx2Tile>(),
            },
        ],
        portable: portable(),
    };
}

/// int8 weights x 15-bit per-vector activations (dtype int8q, `int16_activations.rs`): every
/// kernel sums exact integers, so each gives the bits of the portable integer twin, which is
/// what a target without one runs. The GEMM is one GEMV per vector (each vector
/// has its own scale). x86 runs the AVX2 one where it has AVX2.
pub(crate) static INT8_Q15: Table<Products<i8>> = Table {
    fast: &[
        #[cfg(arm_mve)]
        Kernel {
            target: Target::ArmMve,
            run: Products::by_rows::<arm::int8::I8Mve>(),
        },
        #[cfg(arm_dsp)]
        Kernel {
            target: Target::ArmDsp,
            run: Products::by_rows::<arm::int8::I8Dsp>(),
        },
        #[cfg(target_arch = "aarch64")]
        Kernel {
            target: Target::NeonDotprod,
            run: Products::by_rows::<aarch64::int8::I8Dotprod>(),
        },
        #[cfg(target_arch = "aarch64")]
        Kernel {
            target: Target::Neon,
            run: Products::by_rows::<aarch64::int8::I8Neon>(),
        },
        #[cfg(target_arch = "x86_64")]
        Kernel {
            target: Target::Avx2,
            run: Products::by_rows::<x86::int8q::I8qAvx2>(),
        },
    ],
    portable: Products::by_rows::<Int16Portable>(),
};

/// The int8q table the products run: [`INT8_Q15`], or its twin alone after
/// [`set_int8q_portable`]`(true)`.
#[inline]
pub(crate) fn int8q() -> &'static Table<Products<i8>> {
    #[cfg(feature = "bench")]
    if INT8Q_PORTABLE.load(core::sync::atomic::Ordering::Relaxed) {
        return &INT8_Q15_TWIN;
    }
    &INT8_Q15
}

#[cfg(feature = "bench")]
static INT8Q_PORTABLE: core::sync::atomic::AtomicBool = core::sync::atomic::AtomicBool::new(false);

/// [`INT8_Q15`] without its fast kernels.
#[cfg(feature = "bench")]
static INT8_Q15_TWIN: Table<Products<i8>> = Table {
    fast: &[],
    portable: Products::by_rows::<Int16Portable>(),
};

/// Makes every int8q product of this process run the portable integer twin (`true`) or this
/// machine's int8q kernel again (`false`): with every other kernel the same, a whole model's
/// outputs then show whether the dispatched int8q kernel gives the twin's bits on real
/// activations (tests/int8q.rs, on the demo fixture).
#[cfg(feature = "bench")]
pub fn set_int8q_portable(on: bool) {
    INT8Q_PORTABLE.store(on, core::sync::atomic::Ordering::Relaxed);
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
        #[cfg(arm_mve)]
        Kernel {
            target: Target::ArmMve,
            run: arm::attention::scores,
        },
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
        #[cfg(arm_mve)]
        Kernel {
            target: Target::ArmMve,
            run: arm::attention::pool,
        },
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

/// `dst = src` over the common length (CAP gathering a frame's tokens into blocks).
pub(crate) static COPY_F32: Table<CopyFn> = Table {
    fast: &[
        #[cfg(arm_mve)]
        Kernel {
            target: Target::ArmMve,
            run: arm::attention::copy,
        },
    ],
    portable: portable::copy_f32,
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
        #[cfg(arm_mve)]
        Kernel {
            target: Target::ArmMve,
            run: arm::attention::all_finite,
        },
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
        #[cfg(arm_mve)]
        Kernel {
            target: Target::ArmMve,
            run: arm::attention::exp_shifted,
        },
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
        #[cfg(arm_mve)]
        Kernel {
            target: Target::ArmMve,
            run: arm::attention::sigmoid_in_place,
        },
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
        #[cfg(arm_mve)]
        Kernel {
            target: Target::ArmMve,
            run: arm::attention::tanh_in_place,
        },
        #[cfg(target_arch = "x86_64")]
        Kernel {
            target: Target::Avx2,
            run: exp::avx2::tanh_in_place,
        },
    ],
    portable: exp::tanh_in_place,
};

/// Which target runs a matrix product, per weight type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PerDtype {
    pub f16: Target,
    pub f32: Target,
    pub int8: Target,
    /// int8 weights over integer activations.
    pub int8q: Target,
}

impl PerDtype {
    fn of(f16: Target, f32: Target, int8: Target, int8q: Target) -> Self {
        PerDtype {
            f16,
            f32,
            int8,
            int8q,
        }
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
        gemv: PerDtype::of(
            pick_gemv::<f16>().0,
            pick_gemv::<f32>().0,
            pick_gemv::<i8>().0,
            gemv_in(int8q()).0,
        ),
        gemm: PerDtype::of(
            pick_gemm::<f16>().0,
            pick_gemm::<f32>().0,
            pick_gemm::<i8>().0,
            gemm_in(int8q()).0,
        ),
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
        write!(
            f,
            "f16 {}, f32 {}, int8 {}, int8q {}",
            self.f16, self.f32, self.int8, self.int8q
        )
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
