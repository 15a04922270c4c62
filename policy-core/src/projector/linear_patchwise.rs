//! LPR, linear patchwise reduction: a learned linear map E -> D per token (the run time is
//! `patchwise`, shared with PCA).

use core::fmt;

use super::{check_readouts, patchwise, Kind, KindRecord, ProjectorWeights};
use crate::blob::{Dtype, TensorId, TensorList, Tensors};
use crate::config::{Config, Projector};
use crate::error::{BlobError, ConfigError};

/// LPR's parameter: D values per token.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct LinearPatchwise {
    pub dim: usize,
}

impl From<LinearPatchwise> for Projector {
    fn from(k: LinearPatchwise) -> Self {
        Projector::LinearPatchwise { dim: k.dim }
    }
}

impl Kind for LinearPatchwise {
    const CODE: u8 = 3;
    const NAME: &'static str = "lpr";

    /// P x D values, token-major.
    fn bottleneck(&self, c: &Config) -> usize {
        c.tokens * self.dim
    }

    fn work_len(&self, _: &Config) -> usize {
        0
    }

    fn validate(&self, _: &Config) -> Result<(), ConfigError> {
        check_readouts("dim", self.dim)
    }

    fn tensors(&self, c: &Config, list: &mut TensorList) {
        list.push(TensorId::REDUCE_WEIGHT, Dtype::F16, self.dim, c.embed_dim);
        list.push(TensorId::REDUCE_BIAS, Dtype::F32, 1, self.dim);
    }

    fn encode(&self) -> KindRecord {
        KindRecord::readouts(self.dim)
    }

    fn decode(r: &KindRecord) -> Result<Self, ConfigError> {
        r.expect_one_head()?;
        r.expect_no_qk_dim()?;
        Ok(LinearPatchwise { dim: r.readouts })
    }

    fn weights<'a>(&self, t: &Tensors<'a>) -> Result<ProjectorWeights<'a>, BlobError> {
        patchwise::weights(t)
    }

    fn describe(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "LPR (linear patchwise reduction), D={}", self.dim)
    }
}
