//! PCA: each token centred and projected on C fixed components; the centring is folded into
//! a bias at export, so the run time is `patchwise`, shared with LPR.

use core::fmt;

use super::kind::{check_readouts, Kind, KindRecord};
use super::patchwise;
use crate::blob::tensors::TensorList;
use crate::blob::views::Tensors;
use crate::config::{Config, Projector};
use crate::error::{BlobError, ConfigError};

/// PCA's parameter: C components per token.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Pca {
    pub components: usize,
}

impl From<Pca> for Projector {
    fn from(k: Pca) -> Self {
        Projector::Pca {
            components: k.components,
        }
    }
}

impl Kind for Pca {
    const CODE: u8 = 4;
    const NAME: &'static str = "pca";

    /// P x C values, token-major.
    fn bottleneck(&self, c: &Config) -> usize {
        c.tokens * self.components
    }

    fn work_len(&self, _: &Config) -> usize {
        0
    }

    fn validate(&self, _: &Config) -> Result<(), ConfigError> {
        check_readouts("components", self.components)
    }

    /// The components, and `-components . mean` as the bias.
    fn tensors(&self, c: &Config, list: &mut TensorList) {
        patchwise::tensors(self.components, c, list)
    }

    fn encode(&self) -> KindRecord {
        KindRecord::readouts(self.components)
    }

    fn decode(r: &KindRecord) -> Result<Self, ConfigError> {
        Ok(Pca {
            components: r.single_head_readouts()?,
        })
    }

    type Weights<'a> = patchwise::Weights<'a>;

    fn weights<'a>(&self, t: &Tensors<'a>) -> Result<patchwise::Weights<'a>, BlobError> {
        patchwise::weights(t)
    }

    fn describe(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "PCA, C={}", self.components)
    }
}
