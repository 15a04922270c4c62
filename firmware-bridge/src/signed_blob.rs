//! Signed blobs (feature `signed-blobs`): the firmware refuses a blob whose Ed25519 signature
//! does not verify against a public key compiled into it.
//!
//! What is signed is not the blob itself but [`signed_message`]: a fixed context string and
//! the blob's [`ModelId`] (SHA-256). The context keeps a blob signature from being valid as
//! anything else signed with the same key; signing the id means the controller reads a
//! (possibly 34 MB, external-flash) blob once, for the id it needs for the Hello anyway.
//! The signature is detached (`BLOB.sig`, 64 raw bytes, as `policy-tools sign` writes it), so
//! the blob's bytes, its CRC and its id are the same signed or not.
//!
//! Verification is `verify_strict` (RFC 8032 with the checks that reject small-order keys and
//! non-canonical signatures): one signature verifies for one key and one message only.

use core::fmt;

use ed25519_dalek::{Signature, VerifyingKey};

use crate::identity::{ModelId, MODEL_ID_LEN};

/// Bytes of an Ed25519 public key.
pub const PUBLIC_KEY_LEN: usize = 32;
/// Bytes of an Ed25519 signature (a `.sig` file).
pub const SIGNATURE_LEN: usize = 64;
/// What every signed message starts with (version 1 of this scheme).
pub const SIGNING_CONTEXT: &[u8; 24] = b"navpolicy blob sha256 v1";
/// Bytes of [`signed_message`].
pub const SIGNED_MESSAGE_LEN: usize = SIGNING_CONTEXT.len() + MODEL_ID_LEN;

/// Why a blob's signature was refused. The firmware must then not load the blob.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SignatureError {
    /// The signature is not 64 bytes (a truncated or padded `.sig`).
    WrongLength { got: usize },
    /// The compiled-in public key is not a valid Ed25519 point (a build mistake).
    BadPublicKey,
    /// The signature does not verify: the blob was changed after signing, or was signed by
    /// another key, or the signature belongs to another blob.
    Invalid,
}

impl fmt::Display for SignatureError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SignatureError::WrongLength { got } => write!(
                f,
                "signature is {got} bytes, an Ed25519 signature is {SIGNATURE_LEN}"
            ),
            SignatureError::BadPublicKey => {
                write!(f, "the compiled-in public key is not an Ed25519 key")
            }
            SignatureError::Invalid => write!(
                f,
                "the blob's signature does not verify against the compiled-in public key"
            ),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for SignatureError {}

/// The `Fault::ModelInvalid` code and detail of a refused signature: codes from
/// [`crate::wire::SIGNATURE_REFUSED`] on, after every `BlobError` code (`wire::blob_error_name`
/// names them), the detail the signature's length for `WrongLength`, else 0.
pub fn signature_error_code(e: &SignatureError) -> (u8, u32) {
    let base = crate::wire::SIGNATURE_REFUSED;
    match *e {
        SignatureError::WrongLength { got } => (base, u32::try_from(got).unwrap_or(u32::MAX)),
        SignatureError::BadPublicKey => (base + 1, 0),
        SignatureError::Invalid => (base + 2, 0),
    }
}

/// The message a blob's signature signs: [`SIGNING_CONTEXT`] then the blob's SHA-256.
pub fn signed_message(id: &ModelId) -> [u8; SIGNED_MESSAGE_LEN] {
    let mut m = [0u8; SIGNED_MESSAGE_LEN];
    let (context, digest) = m.split_at_mut(SIGNING_CONTEXT.len());
    context.copy_from_slice(SIGNING_CONTEXT);
    digest.copy_from_slice(id.as_bytes());
    m
}

/// Checks `signature` (a `.sig` file's bytes) over `blob` against `public_key`. Call it at
/// boot, before `Model::from_bytes`; on `Err`, do not load the blob.
pub fn verify_signed_blob(
    blob: &[u8],
    signature: &[u8],
    public_key: &[u8; PUBLIC_KEY_LEN],
) -> Result<(), SignatureError> {
    verify_signed_id(&ModelId::of(blob), signature, public_key)
}

/// [`verify_signed_blob`] for a blob whose id is already computed.
pub fn verify_signed_id(
    id: &ModelId,
    signature: &[u8],
    public_key: &[u8; PUBLIC_KEY_LEN],
) -> Result<(), SignatureError> {
    let signature: &[u8; SIGNATURE_LEN] =
        signature
            .try_into()
            .map_err(|_| SignatureError::WrongLength {
                got: signature.len(),
            })?;
    let key = VerifyingKey::from_bytes(public_key).map_err(|_| SignatureError::BadPublicKey)?;
    key.verify_strict(&signed_message(id), &Signature::from_bytes(signature))
        .map_err(|_| SignatureError::Invalid)
}
