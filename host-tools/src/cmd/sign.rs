//! `policy-tools keygen`, `sign` and `check-signature`: Ed25519 signatures over blobs (the
//! key and signature files are described in `blob_files::signing`).

use std::path::{Path, PathBuf};

use blob_files::signing::{check_file, hex, keygen, sig_path, sign_file};
use clap::{Args, Subcommand};
use firmware_bridge::signed_blob::SIGNATURE_LEN;

use crate::error::ToolError;

#[derive(Subcommand, Debug)]
pub enum SigningCommand {
    /// Make an Ed25519 key pair for signing blobs: NAME.key (secret, 0600) and NAME.pub (hex).
    Keygen(KeygenArgs),
    /// Sign a blob with a secret key: writes the 64-byte detached signature BLOB.sig.
    Sign(SignArgs),
    /// Check a blob's signature against a public key, as the firmware does at boot
    /// (exit 0 valid, 1 refused, 2 bad input).
    CheckSignature(CheckSignatureArgs),
}

#[derive(Args, Debug)]
pub struct KeygenArgs {
    /// Path without extension: NAME.key and NAME.pub are written.
    pub name: PathBuf,
    /// Overwrite existing key files.
    #[arg(long)]
    pub force: bool,
}

#[derive(Args, Debug)]
pub struct SignArgs {
    /// The blob to sign (the blob itself is not changed).
    pub blob: PathBuf,
    /// The secret key file (from `keygen`).
    #[arg(long)]
    pub key: PathBuf,
    /// Signature output [default: BLOB.sig].
    #[arg(short, long)]
    pub out: Option<PathBuf>,
}

#[derive(Args, Debug)]
pub struct CheckSignatureArgs {
    /// The blob whose detached signature is checked.
    pub blob: PathBuf,
    /// The public key file (from `keygen`).
    #[arg(long)]
    pub public_key: PathBuf,
    /// The signature [default: BLOB.sig].
    #[arg(long)]
    pub sig: Option<PathBuf>,
}

/// Runs one command; `Ok(false)` is a refused signature.
pub fn run(cmd: &SigningCommand) -> Result<bool, ToolError> {
    match cmd {
        SigningCommand::Keygen(a) => {
            let public = keygen(&a.name, a.force)?;
            println!("public key {}", hex(&public));
            Ok(true)
        }
        SigningCommand::Sign(a) => {
            let out = a.out.clone().unwrap_or_else(|| sig_path(&a.blob));
            let id = sign_file(&a.blob, &a.key, &out)?;
            println!("signed {id} -> {}", out.display());
            Ok(true)
        }
        SigningCommand::CheckSignature(a) => {
            let sig = a.sig.clone().unwrap_or_else(|| sig_path(&a.blob));
            match check_file(&a.blob, &a.public_key, &sig)? {
                Ok(()) => {
                    println!("signature ok");
                    Ok(true)
                }
                Err(e) => {
                    println!("REFUSED: {}", refusal(&e, &a.blob, &a.public_key, &sig));
                    Ok(false)
                }
            }
        }
    }
}

/// Why the check refused, in the files this command was given (the firmware's own message
/// speaks of its compiled-in key).
fn refusal(
    e: &firmware_bridge::signed_blob::SignatureError,
    blob: &Path,
    public_key: &Path,
    sig: &Path,
) -> String {
    use firmware_bridge::signed_blob::SignatureError;
    match e {
        SignatureError::WrongLength { got } => format!(
            "{}: {got} bytes, an Ed25519 signature is {SIGNATURE_LEN}",
            sig.display()
        ),
        SignatureError::BadPublicKey => {
            format!("{}: not an Ed25519 public key", public_key.display())
        }
        SignatureError::Invalid => format!(
            "{} does not verify as {}'s signature under the public key in {} (the blob \
             changed after signing, another key signed it, or the signature is another blob's)",
            sig.display(),
            blob.display(),
            public_key.display()
        ),
    }
}
