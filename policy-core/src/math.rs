//! Scalar math. `core` has no `sqrt`, `erf` or trigonometry on `no_std`; libm (a port of
//! musl's) provides them with the same results on every target. `exp` and `tanh` are not
//! here: every exp and tanh of the model is the kernels' Cephes form (`kernels::exp`), so the
//! MLPs, the GRU and the softmaxes round alike.

use crate::config::Activation;
use crate::kernels;

/// libm's, correctly rounded like IEEE `sqrt` (core's `f32::sqrt` needs `std`).
#[inline]
pub fn sqrt(x: f32) -> f32 {
    libm::sqrtf(x)
}

/// Applies the MLP activation in place.
pub fn activate(kind: Activation, v: &mut [f32]) {
    match kind {
        Activation::Relu => v.iter_mut().for_each(|x| *x = x.max(0.0)),
        Activation::Tanh => kernels::tanh_in_place(v),
        // nn.GELU(): x * Phi(x) = 0.5 x (1 + erf(x / sqrt 2)).
        Activation::Gelu => v.iter_mut().for_each(|x| {
            *x = 0.5 * *x * (1.0 + libm::erff(*x * core::f32::consts::FRAC_1_SQRT_2))
        }),
        Activation::Identity => {}
    }
}

/// Softmax in place, max-subtracted.
pub fn softmax(v: &mut [f32]) {
    let max = v.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let sum = crate::kernels::exp_shifted(v, max);
    let inv = 1.0 / sum;
    v.iter_mut().for_each(|x| *x *= inv);
}

/// Index of the largest value, the first one on ties (as `torch.argmax`).
pub fn argmax(v: &[f32]) -> usize {
    let mut best = 0;
    for (i, &x) in v.iter().enumerate() {
        if x > v[best] {
            best = i;
        }
    }
    best
}
