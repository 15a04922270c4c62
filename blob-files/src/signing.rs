//! Ed25519 signatures over blobs (`policy-tools keygen`, `sign`, `check-signature`), which
//! firmware built with firmware-bridge's `signed-blobs` feature checks at boot against a
//! public key compiled into it (`firmware_bridge::signed_blob`).
//!
//! Files:
//! - secret key `NAME.key`: the 32-byte Ed25519 seed, raw, created with mode 0600 (and
//!   refused when group or others may read it, as ssh does);
//! - public key `NAME.pub`: 64 lower-case hex digits and a newline;
//! - signature `BLOB.sig`: 64 raw bytes, beside the blob. Detached, because the blob's header
//!   declares its exact size, so a trailer would be a different, unloadable blob, and
//!   because the blob's bytes, CRC and SHA-256 id then stay the same signed or not.

use std::fs::OpenOptions;
use std::io::Write;
use std::path::{Path, PathBuf};

use ed25519_dalek::{Signer, SigningKey};
use firmware_bridge::signed_blob::{
    signed_message, verify_signed_blob, PUBLIC_KEY_LEN, SIGNATURE_LEN,
};
use firmware_bridge::ModelId;

use crate::read::{load_model, read_blob};
use crate::BlobFileError;

/// Bytes of a secret key file (the Ed25519 seed).
pub const SECRET_KEY_LEN: usize = 32;

/// `BLOB.sig`, beside the blob.
pub fn sig_path(blob: &Path) -> PathBuf {
    let mut s = blob.as_os_str().to_owned();
    s.push(".sig");
    PathBuf::from(s)
}

fn with_extension(name: &Path, ext: &str) -> PathBuf {
    let mut s = name.as_os_str().to_owned();
    s.push(ext);
    PathBuf::from(s)
}

pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Writes a fresh key pair `NAME.key` / `NAME.pub`; returns the public key.
pub fn keygen(name: &Path, force: bool) -> Result<[u8; PUBLIC_KEY_LEN], BlobFileError> {
    let mut seed = [0u8; SECRET_KEY_LEN];
    getrandom::fill(&mut seed)
        .map_err(|e| BlobFileError::Signing(format!("no random source for a key: {e}")))?;
    let key = SigningKey::from_bytes(&seed);
    let public = key.verifying_key().to_bytes();
    let secret_path = with_extension(name, ".key");
    let public_path = with_extension(name, ".pub");
    let mut open = OpenOptions::new();
    open.write(true);
    if force {
        open.create(true).truncate(true);
    } else {
        open.create_new(true);
    }
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut open, 0o600);
    let mut f = open
        .open(&secret_path)
        .map_err(|e| BlobFileError::io(&secret_path, e))?;
    #[cfg(unix)]
    {
        // `mode` applies only to a file it creates: an overwritten one is tightened here.
        use std::os::unix::fs::PermissionsExt;
        f.set_permissions(std::fs::Permissions::from_mode(0o600))
            .map_err(|e| BlobFileError::io(&secret_path, e))?;
    }
    f.write_all(&seed)
        .map_err(|e| BlobFileError::io(&secret_path, e))?;
    std::fs::write(&public_path, format!("{}\n", hex(&public)))
        .map_err(|e| BlobFileError::io(&public_path, e))?;
    Ok(public)
}

/// Reads a secret key file, refusing one that group or others may read.
pub fn read_secret_key(path: &Path) -> Result<SigningKey, BlobFileError> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(path)
            .map_err(|e| BlobFileError::io(path, e))?
            .permissions()
            .mode();
        if mode & 0o077 != 0 {
            return Err(BlobFileError::Signing(format!(
                "{}: secret key is readable by others (mode {:o}); chmod 600 it",
                path.display(),
                mode & 0o777
            )));
        }
    }
    let bytes = std::fs::read(path).map_err(|e| BlobFileError::io(path, e))?;
    let seed: [u8; SECRET_KEY_LEN] = bytes.as_slice().try_into().map_err(|_| {
        BlobFileError::Signing(format!(
            "{}: a secret key is {SECRET_KEY_LEN} raw bytes, this file has {}",
            path.display(),
            bytes.len()
        ))
    })?;
    Ok(SigningKey::from_bytes(&seed))
}

/// Reads a public key file: 64 hex digits (surrounding whitespace ignored).
pub fn read_public_key(path: &Path) -> Result<[u8; PUBLIC_KEY_LEN], BlobFileError> {
    let text = std::fs::read_to_string(path).map_err(|e| BlobFileError::io(path, e))?;
    parse_hex_key(text.trim()).ok_or_else(|| {
        BlobFileError::Signing(format!(
            "{}: a public key is {} hex digits",
            path.display(),
            2 * PUBLIC_KEY_LEN
        ))
    })
}

fn parse_hex_key(s: &str) -> Option<[u8; PUBLIC_KEY_LEN]> {
    if s.len() != 2 * PUBLIC_KEY_LEN || !s.is_ascii() {
        return None;
    }
    let mut key = [0u8; PUBLIC_KEY_LEN];
    for (i, b) in key.iter_mut().enumerate() {
        *b = u8::from_str_radix(s.get(2 * i..2 * i + 2)?, 16).ok()?;
    }
    Some(key)
}

/// An Ed25519 signature over `message` (a model update's context and metadata,
/// `firmware_bridge::update::Metadata::signed_message`).
pub fn sign_message(message: &[u8], key: &SigningKey) -> [u8; SIGNATURE_LEN] {
    key.sign(message).to_bytes()
}

/// The detached signature of `blob`'s bytes.
pub fn sign_blob(blob: &[u8], key: &SigningKey) -> [u8; SIGNATURE_LEN] {
    key.sign(&signed_message(&ModelId::of(blob))).to_bytes()
}

/// Signs the blob at `blob` (which must load) into `out`; returns its id.
pub fn sign_file(blob: &Path, key: &Path, out: &Path) -> Result<ModelId, BlobFileError> {
    let key = read_secret_key(key)?;
    let words = read_blob(blob)?;
    // Only a blob the firmware would load is worth a signature.
    load_model(&words, blob)?;
    let sig = sign_blob(words.as_bytes(), &key);
    verify_signed_blob(words.as_bytes(), &sig, &key.verifying_key().to_bytes())
        .map_err(|e| BlobFileError::Signing(format!("fresh signature does not verify: {e}")))?;
    std::fs::write(out, sig).map_err(|e| BlobFileError::io(out, e))?;
    Ok(ModelId::of(words.as_bytes()))
}

/// What the firmware's boot check says of `blob` with signature `sig` and `public_key`.
pub fn check_file(
    blob: &Path,
    public_key: &Path,
    sig: &Path,
) -> Result<Result<(), firmware_bridge::signed_blob::SignatureError>, BlobFileError> {
    let key = read_public_key(public_key)?;
    let blob = std::fs::read(blob).map_err(|e| BlobFileError::io(blob, e))?;
    let sig = std::fs::read(sig).map_err(|e| BlobFileError::io(sig, e))?;
    Ok(verify_signed_blob(&blob, &sig, &key))
}
