//! What LPR and PCA share at run time: a linear map E -> D applied to each token on its own
//! (PCA's components with the centring folded into the bias), written token-major into the
//! bottleneck.

use super::kind::{Areas, Stream};
use crate::blob::tensor_id::TensorId;
use crate::blob::tensors::{Dtype, TensorList};
use crate::blob::views::{Linear, Tensors};
use crate::config::Config;
use crate::error::BlobError;

/// The per-token map.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Weights<'a> {
    pub reduce: Linear<'a>,
}

/// The tensors of a patchwise kind of `d` values per token: the map (f16, D x E), then its
/// bias (f32; PCA's is `-components . mean`).
pub(super) fn tensors(d: usize, c: &Config, list: &mut TensorList) {
    list.push(TensorId::REDUCE_WEIGHT, Dtype::F16, d, c.embed_dim);
    list.push(TensorId::REDUCE_BIAS, Dtype::F32, 1, d);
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
    fn push(&self, _: &Config, index: usize, tokens: &[f32], areas: Areas<'_>) {
        let reduce = &self.reduce;
        let (d, e) = (reduce.weight.rows(), reduce.weight.cols());
        if e == 0 {
            return;
        }
        let n = tokens.len() / e;
        let out = &mut areas.bottleneck[index * d..(index + n) * d];
        reduce.weight.gemm(tokens, n, reduce.bias, out, d);
    }

    /// Every token's values are final as soon as it is in.
    fn finish(&self, _: &Config, _: Areas<'_>) {}
}
