//! What identifies a model: the SHA-256 of the whole blob. The blob's CRC-32 only detects
//! corruption: anyone can change a blob and fix four bytes to keep its CRC, but no one can
//! find another blob with the same SHA-256. The Hello carries this id and the controller
//! compares it with the id of the blob it runs.

use core::fmt;

use policy_core::Model;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

/// Bytes of a [`ModelId`].
pub const MODEL_ID_LEN: usize = 32;

/// SHA-256 of a blob's bytes, all of them, header included.
#[derive(Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct ModelId(pub [u8; MODEL_ID_LEN]);

impl ModelId {
    /// The id of the blob `bytes` (whether or not it loads).
    pub fn of(bytes: &[u8]) -> Self {
        ModelId(Sha256::digest(bytes).into())
    }

    /// The id of the blob `model` was loaded from.
    pub fn of_model(model: &Model<'_>) -> Self {
        Self::of(model.bytes())
    }

    pub const fn as_bytes(&self) -> &[u8; MODEL_ID_LEN] {
        &self.0
    }
}

/// Lower-case hex, 64 digits (`0x`-prefixed with `#`), as `sha256sum` prints it.
impl fmt::LowerHex for ModelId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if f.alternate() {
            f.write_str("0x")?;
        }
        self.0.iter().try_for_each(|b| write!(f, "{b:02x}"))
    }
}

impl fmt::Display for ModelId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "sha256:{self:x}")
    }
}

impl fmt::Debug for ModelId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "ModelId({self:x})")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::format;

    #[test]
    fn is_sha256_and_prints_as_sha256sum_does() {
        // FIPS 180-2's "abc" example.
        let id = ModelId::of(b"abc");
        let hex = "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad";
        assert_eq!(format!("{id:x}"), hex);
        assert_eq!(format!("{id}"), format!("sha256:{hex}"));
        assert_eq!(format!("{id:#x}"), format!("0x{hex}"));
        assert_ne!(ModelId::of(b"abd"), id);
    }
}
