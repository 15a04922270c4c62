//! LPR, linear patchwise reduction: a learned linear map E -> D per token (the run time is
//! `patchwise`, shared with PCA).

use core::fmt;

use super::kind::{check_readouts, Kind, KindRecord};
use super::patchwise;
use crate::blob::tensors::TensorList;
use crate::blob::views::Tensors;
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
        patchwise::tensors(self.dim, c, list)
    }

    fn encode(&self) -> KindRecord {
        KindRecord::readouts(self.dim)
    }

    fn decode(r: &KindRecord) -> Result<Self, ConfigError> {
        Ok(LinearPatchwise {
            dim: r.single_head_readouts()?,
        })
    }

    type Weights<'a> = patchwise::Weights<'a>;

    fn weights<'a>(&self, t: &Tensors<'a>) -> Result<patchwise::Weights<'a>, BlobError> {
        patchwise::weights(t)
    }

    fn describe(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "LPR (linear patchwise reduction), D={}", self.dim)
    }
}
