//! LPR and PCA: a linear map E -> D applied to each token on its own (PCA's components with
//! the centring folded into the bias), written token-major into the bottleneck.

use crate::blob::Linear;
use crate::kernels;

pub(super) fn push_token(reduce: &Linear<'_>, index: usize, token: &[f32], bottleneck: &mut [f32]) {
    let d = reduce.weight.rows;
    let out = &mut bottleneck[index * d..(index + 1) * d];
    kernels::gemv(
        reduce.weight.data,
        d,
        reduce.weight.cols,
        token,
        reduce.bias,
        out,
    );
}
