//! The projectors between the ViT tokens and the GRU, one module per kind. Each kind owns its
//! blob code and name, its bottleneck width, its work-area size, its validation, its tensor
//! list, its part of the config record and its weights; its weights consume tokens one at a
//! time into the work area and the bottleneck (the vector the final linear layer reads), then
//! finish the bottleneck once all P tokens are in. The final linear layer is shared (`step`).
//!
//! The rest of the crate asks [`Projector`] (for the config) or [`ProjectorWeights`] (for a
//! loaded model), and each of those matches on the kind in exactly one place here:
//! [`with_kind!`] and [`ProjectorWeights`]'s dispatch. A new kind is a module implementing
//! [`Kind`] (and its weights' [`Stream`], both in `kind.rs`), a variant of `Projector` and of
//! `ProjectorWeights` (with its `From`), one arm in each of the two dispatches and one line in
//! [`KINDS`]; the compiler points at each.

mod cross_attention;
pub(crate) mod kind;
mod lidar;
mod linear_patchwise;
mod patchwise;
mod pca;
mod pure_attention;
mod self_attention;

use core::fmt;

use crate::blob::tensors::TensorList;
use crate::blob::views::Tensors;
use crate::config::{Config, Projector};
use crate::error::{BlobError, ConfigError};
use kind::{Kind, KindRecord, Stream};

pub(crate) use cross_attention::CrossAttention;
pub(crate) use lidar::Lidar;
pub(crate) use linear_patchwise::LinearPatchwise;
pub(crate) use pca::Pca;
pub(crate) use pure_attention::PureAttention;
pub(crate) use self_attention::SelfAttention;

/// Runs `$body` with `$k` bound to the kind of the `Projector` `$p`, as its own struct.
macro_rules! with_kind {
    ($p:expr, $k:ident => $body:expr) => {
        match $p {
            Projector::CrossAttention { queries, heads } => {
                let $k = CrossAttention { queries, heads };
                $body
            }
            Projector::PureAttention { queries, score } => {
                let $k = PureAttention { queries, score };
                $body
            }
            Projector::LinearPatchwise { dim } => {
                let $k = LinearPatchwise { dim };
                $body
            }
            Projector::Pca { components } => {
                let $k = Pca { components };
                $body
            }
            Projector::SelfAttention { qk_dim, value_dim } => {
                let $k = SelfAttention { qk_dim, value_dim };
                $body
            }
            Projector::Lidar { convs } => {
                let $k = Lidar { convs };
                $body
            }
        }
    };
}

/// A kind's code, the flag bits it defines and its decoder.
#[derive(Clone, Copy)]
pub(crate) struct KindEntry {
    pub code: u8,
    pub flags: u8,
    pub uses_extra: bool,
    decode: fn(&KindRecord) -> Result<Projector, ConfigError>,
}

impl KindEntry {
    pub fn decode(&self, record: &KindRecord) -> Result<Projector, ConfigError> {
        (self.decode)(record)
    }
}

fn decode_as<K: Kind>(record: &KindRecord) -> Result<Projector, ConfigError> {
    K::decode(record).map(Into::into)
}

const fn entry<K: Kind>() -> KindEntry {
    KindEntry {
        code: K::CODE,
        flags: K::FLAGS,
        uses_extra: K::USES_EXTRA,
        decode: decode_as::<K>,
    }
}

/// Every kind by blob code: what decoding reads, from the same constants `code()` returns.
const KINDS: [KindEntry; 6] = [
    entry::<CrossAttention>(),
    entry::<PureAttention>(),
    entry::<LinearPatchwise>(),
    entry::<Pca>(),
    entry::<SelfAttention>(),
    entry::<Lidar>(),
];

fn kind_const<K: Kind>(_: &K) -> (u8, &'static str, bool) {
    (K::CODE, K::NAME, K::STREAMS)
}

impl Projector {
    /// Blob code of the kind (weights/README.md, config record).
    pub fn code(&self) -> u8 {
        with_kind!(*self, k => kind_const(&k).0)
    }

    /// The kind of a blob code; `None` for a code no kind has.
    pub(crate) fn from_code(code: u8) -> Option<KindEntry> {
        KINDS.iter().find(|k| k.code == code).copied()
    }

    pub fn name(&self) -> &'static str {
        with_kind!(*self, k => kind_const(&k).1)
    }

    /// Whether tokens can be consumed one at a time. SAP compares every token with every other;
    /// the lidar encoder's circular padding joins the scan's two ends.
    pub fn streams(&self) -> bool {
        with_kind!(*self, k => kind_const(&k).2)
    }

    pub(crate) fn bottleneck(&self, c: &Config) -> usize {
        with_kind!(*self, k => k.bottleneck(c))
    }

    pub(crate) fn work_len(&self, c: &Config) -> usize {
        with_kind!(*self, k => k.work_len(c))
    }

    pub(crate) fn validate(&self, c: &Config) -> Result<(), ConfigError> {
        with_kind!(*self, k => k.validate(c))
    }

    pub(crate) fn push_tensors(&self, c: &Config, list: &mut TensorList) {
        with_kind!(*self, k => k.tensors(c, list))
    }

    pub(crate) fn encode(&self) -> KindRecord {
        with_kind!(*self, k => k.encode())
    }

    pub(crate) fn weights<'a>(&self, t: &Tensors<'a>) -> Result<ProjectorWeights<'a>, BlobError> {
        with_kind!(*self, k => k.weights(t).map(ProjectorWeights::from))
    }
}

/// The kind and its parameters, e.g. `CAP (cross-attention pooling), K=4, heads=4`.
impl fmt::Display for Projector {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        with_kind!(*self, k => k.describe(f))
    }
}

/// A loaded projector: its kind's weights, which carry the kind's parameters, so weights and
/// parameters cannot disagree.
#[derive(Clone, Copy, Debug)]
pub(crate) enum ProjectorWeights<'a> {
    CrossAttention(cross_attention::Weights<'a>),
    PureAttention(pure_attention::Weights<'a>),
    /// LPR and PCA are the same at run time: a linear map per token.
    Patchwise(patchwise::Weights<'a>),
    SelfAttention(self_attention::Weights<'a>),
    Lidar(lidar::Weights<'a>),
}

/// Each kind's weights into their variant (what [`Projector::weights`] returns).
macro_rules! weights_into_variant {
    ($($module:ident => $variant:ident),* $(,)?) => {
        $(
            impl<'a> From<$module::Weights<'a>> for ProjectorWeights<'a> {
                fn from(w: $module::Weights<'a>) -> Self {
                    ProjectorWeights::$variant(w)
                }
            }
        )*
    };
}

weights_into_variant! {
    cross_attention => CrossAttention,
    pure_attention => PureAttention,
    patchwise => Patchwise,
    self_attention => SelfAttention,
    lidar => Lidar,
}

impl ProjectorWeights<'_> {
    /// What the kind's weights do with a frame (`Stream::begin`, `push`, `finish`).
    pub fn stream(&self) -> &dyn Stream {
        match self {
            ProjectorWeights::CrossAttention(w) => w,
            ProjectorWeights::PureAttention(w) => w,
            ProjectorWeights::Patchwise(w) => w,
            ProjectorWeights::SelfAttention(w) => w,
            ProjectorWeights::Lidar(w) => w,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::AttentionScore;

    fn samples() -> [Projector; 7] {
        [
            Projector::CrossAttention {
                queries: 3,
                heads: 2,
            },
            Projector::PureAttention {
                queries: 2,
                score: AttentionScore::Dot,
            },
            Projector::PureAttention {
                queries: 5,
                score: AttentionScore::Cosine,
            },
            Projector::LinearPatchwise { dim: 7 },
            Projector::Pca { components: 6 },
            Projector::SelfAttention {
                qk_dim: 9,
                value_dim: 4,
            },
            Projector::Lidar {
                convs: lidar::tests::sample(),
            },
        ]
    }

    #[test]
    fn every_kind_decodes_what_it_encodes_under_its_own_code() {
        for p in samples() {
            let entry = Projector::from_code(p.code()).expect("a code of the table");
            assert_eq!(entry.decode(&p.encode()), Ok(p), "{p:?}");
            assert_eq!(p.encode().flags & !entry.flags, 0, "{p:?}");
        }
    }

    #[test]
    fn codes_are_distinct_and_nonzero() {
        for (i, a) in KINDS.iter().enumerate() {
            assert_ne!(a.code, 0);
            for b in &KINDS[i + 1..] {
                assert_ne!(a.code, b.code);
            }
        }
        assert!(Projector::from_code(0).is_none());
        assert!(Projector::from_code(7).is_none());
    }
}
