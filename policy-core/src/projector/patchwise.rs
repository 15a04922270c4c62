//! What LPR and PCA share at run time: a linear map E -> D applied to each token on its own
//! (PCA's components with the centring folded into the bias), written token-major into the
//! bottleneck.

use super::kind::Stream;
use crate::blob::tensor_id::TensorId;
use crate::blob::views::{Linear, Tensors};
use crate::config::Config;
use crate::error::BlobError;

/// The per-token map.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Weights<'a> {
    pub reduce: Linear<'a>,
}

/// The weights of a patchwise kind: `proj.reduce_weight` and `proj.reduce_bias`.
pub(super) fn weights<'a>(t: &Tensors<'a>) -> Result<Weights<'a>, BlobError> {
    Ok(Weights {
        reduce: t.linear(TensorId::REDUCE_WEIGHT, TensorId::REDUCE_BIAS)?,
    })
}

impl Stream for Weights<'_> {
    /// Tokens `index..` (whole tokens, `tokens.len()` a multiple of E) into their rows of the
    /// bottleneck, all at once (each weight converted once per four tokens).
    fn push(
        &self,
        _: &Config,
        index: usize,
        tokens: &[f32],
        bottleneck: &mut [f32],
        _: &mut [f32],
    ) {
        let reduce = &self.reduce;
        let (d, e) = (reduce.weight.rows(), reduce.weight.cols());
        if e == 0 {
            return;
        }
        let n = tokens.len() / e;
        let out = &mut bottleneck[index * d..(index + n) * d];
        reduce.weight.gemm(tokens, n, reduce.bias, out, d);
    }

    /// Every token's values are final as soon as it is in.
    fn finish(&self, _: &Config, _: &mut [f32], _: &mut [f32]) {}
}
