//! Validates a blob once and exposes its tensors in place (zero-copy).

use half::f16;

use super::{
    decode_config, expected_tensors, header_size, Dtype, TensorId, TensorSpec, CHECKSUM_START,
    CONFIG_OFFSET, CONFIG_SIZE, ENTRY_SIZE, FORMAT_VERSION, MAGIC, MAX_TENSORS, TABLE_OFFSET,
    TENSOR_ALIGN,
};
use crate::checksum::crc32;
use crate::config::{Config, Projector, MAX_LAYERS};
use crate::error::BlobError;

/// A row-major f16 matrix borrowed from the blob.
#[derive(Clone, Copy, Debug)]
pub(crate) struct MatF16<'a> {
    pub data: &'a [f16],
    pub rows: usize,
    pub cols: usize,
}

impl<'a> MatF16<'a> {
    pub const EMPTY: Self = MatF16 {
        data: &[],
        rows: 0,
        cols: 0,
    };

    pub fn row(&self, r: usize) -> &'a [f16] {
        &self.data[r * self.cols..(r + 1) * self.cols]
    }

    /// Rows `start..start + n` as a matrix of their own.
    pub fn rows_slice(&self, start: usize, n: usize) -> MatF16<'a> {
        MatF16 {
            data: &self.data[start * self.cols..(start + n) * self.cols],
            rows: n,
            cols: self.cols,
        }
    }
}

/// A row-major f32 matrix borrowed from the blob.
#[derive(Clone, Copy, Debug)]
pub(crate) struct MatF32<'a> {
    pub data: &'a [f32],
    pub rows: usize,
    pub cols: usize,
}

impl<'a> MatF32<'a> {
    pub fn row(&self, r: usize) -> &'a [f32] {
        &self.data[r * self.cols..(r + 1) * self.cols]
    }
}

/// `y = W x + b`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Linear<'a> {
    pub weight: MatF16<'a>,
    pub bias: &'a [f32],
}

#[derive(Clone, Copy, Debug)]
pub(crate) struct GruLayer<'a> {
    pub w_ih: MatF16<'a>,
    pub w_hh: MatF16<'a>,
    pub b_ih: &'a [f32],
    pub b_hh: &'a [f32],
}

impl GruLayer<'_> {
    const EMPTY: Self = GruLayer {
        w_ih: MatF16::EMPTY,
        w_hh: MatF16::EMPTY,
        b_ih: &[],
        b_hh: &[],
    };
}

/// The projector's folded weights (weights/README.md, "Folding").
#[derive(Clone, Copy, Debug)]
pub(crate) enum ProjectorWeights<'a> {
    CrossAttention {
        scores: MatF32<'a>,
        value: MatF16<'a>,
    },
    PureAttention {
        scores: MatF32<'a>,
    },
    /// LPR and PCA are the same at run time: a linear map per token.
    Patchwise {
        reduce: Linear<'a>,
    },
    SelfAttention {
        query: Linear<'a>,
        key: Linear<'a>,
        value: Linear<'a>,
    },
}

/// A validated model: the config and borrowed views of every tensor.
#[derive(Clone, Copy, Debug)]
pub struct Model<'a> {
    pub(crate) config: Config,
    pub(crate) projector: ProjectorWeights<'a>,
    pub(crate) out: Linear<'a>,
    pub(crate) odom: Linear<'a>,
    pub(crate) action_embedding: MatF16<'a>,
    pub(crate) goal: Linear<'a>,
    pub(crate) gru: [GruLayer<'a>; MAX_LAYERS],
    pub(crate) policy: Linear<'a>,
    pub(crate) aux: Linear<'a>,
    pub(crate) value: Option<Linear<'a>>,
    pub(crate) actions: MatF32<'a>,
    checksum: u32,
    size: usize,
    bytes: &'a [u8],
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn u32_at(b: &[u8], at: usize) -> usize {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]]) as usize
}

/// One tensor's bytes, checked against its spec.
#[derive(Clone, Copy)]
struct Located<'a> {
    spec: TensorSpec,
    bytes: &'a [u8],
}

impl<'a> Model<'a> {
    /// Validates `bytes` as a blob: magic, version, size, checksum, config, and every tensor's
    /// dtype, shape, offset, alignment and values. Nothing is read out of bounds and nothing
    /// panics, whatever the bytes.
    pub fn from_bytes(bytes: &'a [u8]) -> Result<Self, BlobError> {
        if cfg!(target_endian = "big") {
            return Err(BlobError::BigEndianTarget);
        }
        let min = header_size(0);
        if bytes.len() < min {
            return Err(BlobError::TooShort {
                needed: min,
                got: bytes.len(),
            });
        }
        if bytes[..8] != MAGIC {
            return Err(BlobError::BadMagic);
        }
        let version = u16_at(bytes, 8);
        if version != FORMAT_VERSION {
            return Err(BlobError::UnsupportedVersion(version));
        }
        let declared = u32_at(bytes, 12);
        if declared != bytes.len() {
            return Err(BlobError::SizeMismatch {
                declared,
                actual: bytes.len(),
            });
        }
        let stored = u32_at(bytes, 16) as u32;
        let computed = crc32(&bytes[CHECKSUM_START..]);
        if stored != computed {
            return Err(BlobError::ChecksumMismatch { stored, computed });
        }
        if !(bytes.as_ptr() as usize).is_multiple_of(4) {
            return Err(BlobError::MisalignedBase);
        }
        let mut record = [0u8; CONFIG_SIZE];
        record.copy_from_slice(&bytes[CONFIG_OFFSET..CONFIG_OFFSET + CONFIG_SIZE]);
        let config = decode_config(&record)?;
        let expected = expected_tensors(&config);
        let expected = expected.as_slice();

        let count = u32_at(bytes, TABLE_OFFSET);
        if count > MAX_TENSORS {
            return Err(BlobError::BadHeaderSize {
                declared: count,
                expected: expected.len(),
            });
        }
        let header = header_size(count);
        let declared_header = u16_at(bytes, 10) as usize;
        if declared_header != header {
            return Err(BlobError::BadHeaderSize {
                declared: declared_header,
                expected: header,
            });
        }
        if bytes.len() < header {
            return Err(BlobError::TooShort {
                needed: header,
                got: bytes.len(),
            });
        }

        let blank = Located {
            spec: expected[0],
            bytes: &[],
        };
        let mut found = [blank; MAX_TENSORS];
        let mut seen = 0u64;
        let mut prev_end = header;
        for i in 0..count {
            let at = TABLE_OFFSET + 4 + ENTRY_SIZE * i;
            let id = TensorId(u16_at(bytes, at));
            let dtype = bytes[at + 2];
            if bytes[at + 3] != 0 {
                return Err(BlobError::NonZeroReserved { offset: at + 3 });
            }
            let (rows, cols) = (u32_at(bytes, at + 4), u32_at(bytes, at + 8));
            let (offset, len) = (u32_at(bytes, at + 12), u32_at(bytes, at + 16));
            let Some(slot) = expected.iter().position(|s| s.id == id) else {
                return Err(BlobError::UnknownTensor { id: id.0 });
            };
            if seen & (1 << slot) != 0 {
                return Err(BlobError::DuplicateTensor(id));
            }
            seen |= 1 << slot;
            let spec = expected[slot];
            if dtype != spec.dtype as u8 {
                return Err(BlobError::WrongDtype {
                    tensor: id,
                    expected: spec.dtype as u8,
                    found: dtype,
                });
            }
            if (rows, cols) != (spec.rows, spec.cols) {
                return Err(BlobError::WrongShape {
                    tensor: id,
                    expected: (spec.rows, spec.cols),
                    found: (rows, cols),
                });
            }
            if len != spec.bytes() {
                return Err(BlobError::WrongLength {
                    tensor: id,
                    expected: spec.bytes(),
                    found: len,
                });
            }
            if offset % TENSOR_ALIGN != 0 {
                return Err(BlobError::MisalignedTensor { tensor: id, offset });
            }
            if offset < prev_end {
                return Err(BlobError::Overlap { tensor: id });
            }
            let end = match offset.checked_add(len) {
                Some(end) if end <= bytes.len() => end,
                _ => {
                    return Err(BlobError::OutOfBounds {
                        tensor: id,
                        end: offset.saturating_add(len),
                        size: bytes.len(),
                    })
                }
            };
            prev_end = end;
            found[slot] = Located {
                spec,
                bytes: &bytes[offset..end],
            };
        }
        if let Some(missing) = expected
            .iter()
            .enumerate()
            .find(|(i, _)| seen & (1 << i) == 0)
        {
            return Err(BlobError::MissingTensor(missing.1.id));
        }
        for t in &found[..expected.len()] {
            check_finite(t)?;
        }
        let get = |id: TensorId| found[expected.iter().position(|s| s.id == id).unwrap_or(0)];
        let f16s = |id| mat_f16(get(id));
        let f32s = |id| mat_f32(get(id));
        let linear = |w, b| -> Result<Linear<'a>, BlobError> {
            Ok(Linear {
                weight: f16s(w)?,
                bias: f32s(b)?.data,
            })
        };

        let projector = match config.projector {
            Projector::CrossAttention { .. } => ProjectorWeights::CrossAttention {
                scores: f32s(TensorId::SCORE_VECTORS)?,
                value: f16s(TensorId::VALUE_WEIGHT)?,
            },
            Projector::PureAttention { .. } => ProjectorWeights::PureAttention {
                scores: f32s(TensorId::SCORE_VECTORS)?,
            },
            Projector::LinearPatchwise { .. } | Projector::Pca { .. } => {
                ProjectorWeights::Patchwise {
                    reduce: linear(TensorId::REDUCE_WEIGHT, TensorId::REDUCE_BIAS)?,
                }
            }
            Projector::SelfAttention { .. } => ProjectorWeights::SelfAttention {
                query: linear(TensorId::SAP_QUERY_WEIGHT, TensorId::SAP_QUERY_BIAS)?,
                key: linear(TensorId::SAP_KEY_WEIGHT, TensorId::SAP_KEY_BIAS)?,
                value: linear(TensorId::SAP_VALUE_WEIGHT, TensorId::SAP_VALUE_BIAS)?,
            },
        };
        let mut gru = [GruLayer::EMPTY; MAX_LAYERS];
        for (layer, g) in gru.iter_mut().enumerate().take(config.num_layers) {
            *g = GruLayer {
                w_ih: f16s(TensorId::gru_w_ih(layer))?,
                w_hh: f16s(TensorId::gru_w_hh(layer))?,
                b_ih: f32s(TensorId::gru_b_ih(layer))?.data,
                b_hh: f32s(TensorId::gru_b_hh(layer))?.data,
            };
        }
        let value = if config.has_value_head {
            Some(linear(
                TensorId::VALUE_HEAD_WEIGHT,
                TensorId::VALUE_HEAD_BIAS,
            )?)
        } else {
            None
        };
        Ok(Model {
            config,
            projector,
            out: linear(TensorId::OUT_WEIGHT, TensorId::OUT_BIAS)?,
            odom: linear(TensorId::ODOM_WEIGHT, TensorId::ODOM_BIAS)?,
            action_embedding: f16s(TensorId::ACTION_EMBEDDING)?,
            goal: linear(TensorId::GOAL_WEIGHT, TensorId::GOAL_BIAS)?,
            gru,
            policy: linear(TensorId::POLICY_WEIGHT, TensorId::POLICY_BIAS)?,
            aux: linear(TensorId::AUX_WEIGHT, TensorId::AUX_BIAS)?,
            value,
            actions: f32s(TensorId::ACTIONS)?,
            checksum: stored,
            size: bytes.len(),
            bytes,
        })
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The blob's CRC-32, as stored (and verified) in its header.
    pub fn checksum(&self) -> u32 {
        self.checksum
    }

    /// Bytes of the blob (what flash must hold).
    pub fn blob_size(&self) -> usize {
        self.size
    }

    /// The whole blob as validated, for what identifies or signs it (a hash, a signature).
    pub fn bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// The (v, w) velocity pair of an action.
    pub fn action_velocity(&self, action: usize) -> Option<(f32, f32)> {
        (action < self.actions.rows).then(|| {
            let r = self.actions.row(action);
            (r[0], r[1])
        })
    }
}

fn check_finite(t: &Located<'_>) -> Result<(), BlobError> {
    let bad = match t.spec.dtype {
        // An f16 is Inf or NaN when all five exponent bits are set.
        Dtype::F16 => t.bytes.chunks_exact(2).position(|c| c[1] & 0x7C == 0x7C),
        Dtype::F32 => t
            .bytes
            .chunks_exact(4)
            .position(|c| !f32::from_le_bytes([c[0], c[1], c[2], c[3]]).is_finite()),
    };
    match bad {
        Some(index) => Err(BlobError::NonFinite {
            tensor: t.spec.id,
            index,
        }),
        None => Ok(()),
    }
}

fn mat_f16(t: Located<'_>) -> Result<MatF16<'_>, BlobError> {
    // Alignment was checked (4-aligned base, 64-aligned offsets), so the cast cannot fail; the
    // error path only guards against a bug, it is not reachable from input.
    let data: &[f16] = bytemuck::try_cast_slice(t.bytes).map_err(|_| BlobError::MisalignedBase)?;
    Ok(MatF16 {
        data,
        rows: t.spec.rows,
        cols: t.spec.cols,
    })
}

fn mat_f32(t: Located<'_>) -> Result<MatF32<'_>, BlobError> {
    let data: &[f32] = bytemuck::try_cast_slice(t.bytes).map_err(|_| BlobError::MisalignedBase)?;
    Ok(MatF32 {
        data,
        rows: t.spec.rows,
        cols: t.spec.cols,
    })
}
