//! The 64-byte config record (weights/README.md, section 5): the common fields here, the
//! projector's part (kind code, flags, readouts, heads, qk_dim, and for the lidar encoder the
//! last 8 bytes) from its kind.

use super::layout::field::record as f;
use super::layout::{put, read_u32, CONFIG_OFFSET, CONFIG_SIZE};
use super::tensors::blob_size;
use crate::config::{Activation, Config, Projector};
use crate::error::{BlobError, ConfigError};
use crate::projector::kind::KindRecord;

/// Encodes the 64-byte config record.
pub fn encode_config(c: &Config) -> [u8; CONFIG_SIZE] {
    let mut out = [0u8; CONFIG_SIZE];
    let kind = c.projector.encode();
    out[f::PROJECTOR] = c.projector.code();
    out[f::PROJECTOR_FLAGS] = kind.flags;
    out[f::ACTIVATION] = c.activation.code();
    out[f::FLAGS] = u8::from(c.has_value_head);
    let fields = [
        (f::TOKENS, c.tokens),
        (f::EMBED_DIM, c.embed_dim),
        (f::READOUTS, kind.readouts),
        (f::HEADS, kind.heads),
        (f::QK_DIM, kind.qk_dim),
        (f::VISUAL_DIM, c.visual_dim),
        (f::ODOM_DIM, c.odom_dim),
        (f::NUM_ACTIONS, c.num_actions),
        (f::ACTION_EMBED_DIM, c.action_embed_dim),
        (f::GOAL_DIM, c.goal_dim),
        (f::HIDDEN_SIZE, c.hidden_size),
        (f::NUM_LAYERS, c.num_layers),
    ];
    for (at, v) in fields {
        put(&mut out, at, &(v as u32).to_le_bytes());
    }
    put(&mut out, f::RESERVED, &kind.extra);
    put(&mut out, f::RESET_RADIUS, &c.reset_radius.to_le_bytes());
    out
}

/// Decodes and validates the 64-byte config record.
pub fn decode_config(b: &[u8; CONFIG_SIZE]) -> Result<Config, BlobError> {
    let code = b[f::PROJECTOR];
    let kind = Projector::from_code(code);
    let proj_flags = b[f::PROJECTOR_FLAGS];
    if proj_flags & !kind.map_or(0, |k| k.flags) != 0 {
        return Err(ConfigError::UnknownFlags {
            field: "projector flags",
            value: proj_flags,
        }
        .into());
    }
    if b[f::FLAGS] & !1 != 0 {
        return Err(ConfigError::UnknownFlags {
            field: "flags",
            value: b[f::FLAGS],
        }
        .into());
    }
    let mut extra = [0u8; 8];
    extra.copy_from_slice(&b[f::RESERVED]);
    let record = KindRecord {
        flags: proj_flags,
        readouts: read_u32(b, f::READOUTS),
        heads: read_u32(b, f::HEADS),
        qk_dim: read_u32(b, f::QK_DIM),
        extra,
    };
    let projector = kind
        .ok_or(ConfigError::UnknownProjector(code))?
        .decode(&record)?;
    let activation = b[f::ACTIVATION];
    let activation =
        Activation::from_code(activation).ok_or(ConfigError::UnknownActivation(activation))?;
    let config = Config {
        projector,
        tokens: read_u32(b, f::TOKENS),
        embed_dim: read_u32(b, f::EMBED_DIM),
        visual_dim: read_u32(b, f::VISUAL_DIM),
        odom_dim: read_u32(b, f::ODOM_DIM),
        num_actions: read_u32(b, f::NUM_ACTIONS),
        action_embed_dim: read_u32(b, f::ACTION_EMBED_DIM),
        goal_dim: read_u32(b, f::GOAL_DIM),
        hidden_size: read_u32(b, f::HIDDEN_SIZE),
        num_layers: read_u32(b, f::NUM_LAYERS),
        activation,
        has_value_head: b[f::FLAGS] & 1 != 0,
        reset_radius: f32::from_bits(read_u32(b, f::RESET_RADIUS) as u32),
    };
    let reserved = if kind.is_some_and(|k| k.uses_extra) {
        0..0
    } else {
        f::RESERVED
    };
    if let Some(offset) = reserved.into_iter().find(|&i| b[i] != 0) {
        return Err(BlobError::NonZeroReserved {
            offset: CONFIG_OFFSET + offset,
        });
    }
    config.validate()?;
    if blob_size(&config).is_none() {
        return Err(ConfigError::TooLarge.into());
    }
    Ok(config)
}
