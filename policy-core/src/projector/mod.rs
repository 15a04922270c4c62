//! The projectors between the ViT tokens and the GRU, one module per kind. Each kind owns its
//! blob code and name, its bottleneck width, its work-area size, its validation, its tensor
//! list, its part of the config record and its weights; its weights consume tokens one at a
//! time into the work area and the bottleneck (the vector the final linear layer reads), then
//! finish the bottleneck once all P tokens are in. The final linear layer is shared (`step`).
//!
//! The rest of the crate asks [`Projector`] (for the config) or [`ProjectorWeights`] (for a
//! loaded model), and each of those matches on the kind in exactly one place here:
//! [`with_kind!`] and [`ProjectorWeights`]'s dispatch. A new kind is a module implementing
//! [`Kind`] (and its weights' [`Stream`]), a variant of `Projector` and of `ProjectorWeights`,
//! one arm in each of the two dispatches and one line in [`KINDS`]; the compiler points at each.

mod cross_attention;
mod lidar;
mod linear_patchwise;
mod patchwise;
mod pca;
mod pure_attention;
mod self_attention;

use core::fmt;

use crate::blob::{TensorList, Tensors};
use crate::config::{Config, Projector, MAX_READOUTS};
use crate::error::{BlobError, ConfigError};

pub(crate) use cross_attention::CrossAttention;
pub(crate) use lidar::Lidar;
pub(crate) use linear_patchwise::LinearPatchwise;
pub(crate) use pca::Pca;
pub(crate) use pure_attention::PureAttention;
pub(crate) use self_attention::SelfAttention;

/// The projector's part of the config record (weights/README.md, section 5): what a kind
/// stores of its parameters. Fields a kind does not use hold their neutral value (1 head, no
/// query/key width, no flags), and its decoder refuses anything else.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct KindRecord {
    pub flags: u8,
    /// K for CAP/PAP, D for LPR, C for PCA, value_dim for SAP.
    pub readouts: usize,
    pub heads: usize,
    pub qk_dim: usize,
    /// The record's last 8 bytes: zero (reserved) for every kind but the lidar encoder.
    pub extra: [u8; 8],
}

impl KindRecord {
    /// A kind that stores only its readout count.
    pub const fn readouts(readouts: usize) -> Self {
        KindRecord {
            flags: 0,
            readouts,
            heads: 1,
            qk_dim: 0,
            extra: [0; 8],
        }
    }

    /// Refuses a head count other than one (a single-head kind).
    pub fn expect_one_head(&self) -> Result<(), ConfigError> {
        if self.heads == 1 {
            Ok(())
        } else {
            Err(ConfigError::OutOfRange {
                field: "heads",
                value: self.heads,
                max: 1,
            })
        }
    }

    /// Refuses a query/key width (a kind without self-attention).
    pub fn expect_no_qk_dim(&self) -> Result<(), ConfigError> {
        if self.qk_dim == 0 {
            Ok(())
        } else {
            Err(ConfigError::OutOfRange {
                field: "qk_dim",
                value: self.qk_dim,
                max: 0,
            })
        }
    }
}

/// Refuses a readout count (queries, dims, components) outside `1..=MAX_READOUTS`.
pub(crate) fn check_readouts(field: &'static str, value: usize) -> Result<(), ConfigError> {
    if value == 0 || value > MAX_READOUTS {
        Err(ConfigError::OutOfRange {
            field,
            value,
            max: MAX_READOUTS,
        })
    } else {
        Ok(())
    }
}

/// One projector kind, with its parameters as fields.
pub(crate) trait Kind: Copy + Into<Projector> {
    /// Blob code (config record byte 0).
    const CODE: u8;
    /// Short name, as in config.json.
    const NAME: &'static str;
    /// Bits of the record's projector-flags byte the kind defines.
    const FLAGS: u8 = 0;
    /// Whether tokens can be consumed one at a time.
    const STREAMS: bool = true;
    /// Whether the record's last 8 bytes hold parameters (else they must be zero).
    const USES_EXTRA: bool = false;

    /// Width of the bottleneck, the vector the final linear layer reads.
    fn bottleneck(&self, c: &Config) -> usize;
    /// f32 values of the work area the kind's weights stream into.
    fn work_len(&self, c: &Config) -> usize;
    /// Checks the parameters (the config's common fields are already in range).
    fn validate(&self, c: &Config) -> Result<(), ConfigError>;
    /// Appends the kind's tensors (before the shared `proj.out_*`), in blob order.
    fn tensors(&self, c: &Config, list: &mut TensorList);
    fn encode(&self) -> KindRecord;
    fn decode(record: &KindRecord) -> Result<Self, ConfigError>;
    /// Its weights, views of the tensors it listed.
    fn weights<'a>(&self, t: &Tensors<'a>) -> Result<ProjectorWeights<'a>, BlobError>;
    /// A line for people (`policy-tools inspect`).
    fn describe(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result;
}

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
        with_kind!(*self, k => k.weights(t))
    }
}

/// The kind and its parameters, e.g. `CAP (cross-attention pooling), K=4, heads=4`.
impl fmt::Display for Projector {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        with_kind!(*self, k => k.describe(f))
    }
}

/// What a kind's weights do with a frame.
pub(crate) trait Stream {
    /// Clears the accumulators before the first token of a frame.
    fn begin(&self, _work: &mut [f32]) {}
    /// Folds tokens `index..` (whole tokens of E finite values each) into the frame.
    fn push(
        &self,
        c: &Config,
        index: usize,
        tokens: &[f32],
        bottleneck: &mut [f32],
        work: &mut [f32],
    );
    /// Turns the accumulated state into the bottleneck vector.
    fn finish(&self, c: &Config, bottleneck: &mut [f32], work: &mut [f32]);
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

impl ProjectorWeights<'_> {
    fn stream(&self) -> &dyn Stream {
        match self {
            ProjectorWeights::CrossAttention(w) => w,
            ProjectorWeights::PureAttention(w) => w,
            ProjectorWeights::Patchwise(w) => w,
            ProjectorWeights::SelfAttention(w) => w,
            ProjectorWeights::Lidar(w) => w,
        }
    }

    pub fn begin(&self, work: &mut [f32]) {
        self.stream().begin(work)
    }

    pub fn push(
        &self,
        c: &Config,
        index: usize,
        tokens: &[f32],
        bottleneck: &mut [f32],
        work: &mut [f32],
    ) {
        self.stream().push(c, index, tokens, bottleneck, work)
    }

    pub fn finish(&self, c: &Config, bottleneck: &mut [f32], work: &mut [f32]) {
        self.stream().finish(c, bottleneck, work)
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
