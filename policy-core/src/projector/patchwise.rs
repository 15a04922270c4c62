//! LPR and PCA: a linear map E -> D applied to each token on its own (PCA's components with
//! the centring folded into the bias), written token-major into the bottleneck.

use crate::blob::Linear;
use crate::kernels;

/// Tokens `index..` (whole tokens, `tokens.len()` a multiple of E) into their rows of the
/// bottleneck, all at once (each weight converted once per four tokens).
pub(super) fn push_tokens(
    reduce: &Linear<'_>,
    index: usize,
    tokens: &[f32],
    bottleneck: &mut [f32],
) {
    let (d, e) = (reduce.weight.rows, reduce.weight.cols);
    if e == 0 {
        return;
    }
    let n = tokens.len() / e;
    let out = &mut bottleneck[index * d..(index + n) * d];
    kernels::gemm(reduce.weight.data, d, e, tokens, n, reduce.bias, out, d);
}
