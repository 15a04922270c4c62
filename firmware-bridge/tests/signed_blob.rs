//! Signed blobs: a signature verifies for its blob and key only. Flipping any byte of the
//! blob, using another blob's signature, or a truncated signature is refused.

mod common;

use common::*;
use ed25519_dalek::{Signer, SigningKey};
use firmware_bridge::signed_blob::{
    signed_message, verify_signed_blob, SignatureError, SIGNATURE_LEN,
};
use policy_core::{Activation, AlignedBuf, Config, Projector};

fn key(seed: u8) -> SigningKey {
    SigningKey::from_bytes(&[seed; 32])
}

/// What `policy-tools sign` writes into `BLOB.sig`.
fn sign(blob: &[u8], key: &SigningKey) -> [u8; SIGNATURE_LEN] {
    key.sign(&signed_message(&ModelId::of(blob))).to_bytes()
}

/// A random blob for `config` from `seed`, its signature by `key(key_seed)` and that key's
/// public half; the signature verifies.
fn signed(config: &Config, seed: u64, key_seed: u8) -> (AlignedBuf, [u8; SIGNATURE_LEN], [u8; 32]) {
    let k = key(key_seed);
    let public = k.verifying_key().to_bytes();
    let blob = random_blob(config, seed, 0.0);
    let sig = sign(blob.as_bytes(), &k);
    assert_eq!(verify_signed_blob(blob.as_bytes(), &sig, &public), Ok(()));
    (blob, sig, public)
}

/// With `flip` xored into byte `at` of `blob`, the signature does not verify; `blob` is left
/// as it was.
fn assert_flip_refused(blob: &mut [u8], at: usize, flip: u8, sig: &[u8], public: &[u8; 32]) {
    blob[at] ^= flip;
    assert_eq!(
        verify_signed_blob(blob, sig, public),
        Err(SignatureError::Invalid),
        "byte {at} of {} flipped by {flip:#04x}",
        blob.len()
    );
    blob[at] ^= flip;
}

/// The smallest model the reader takes, so every byte can be flipped in turn.
fn tiny() -> Config {
    Config {
        projector: Projector::LinearPatchwise { dim: 1 },
        tokens: 1,
        embed_dim: 2,
        visual_dim: 2,
        odom_dim: 1,
        num_actions: 4,
        action_embed_dim: 1,
        goal_dim: 1,
        hidden_size: 2,
        num_layers: 1,
        activation: Activation::Relu,
        has_value_head: false,
        reset_radius: 2.0,
    }
}

#[test]
fn a_signed_blob_verifies_and_a_flipped_byte_anywhere_is_refused() {
    let (blob, sig, public) = signed(&tiny(), 5, 1);
    let blob = blob.as_bytes();
    let mut bad = blob.to_vec();
    for at in 0..bad.len() {
        for flip in [0x01u8, 0x80] {
            assert_flip_refused(&mut bad, at, flip, &sig, &public);
        }
    }
    // A byte more or less is another blob too.
    assert!(verify_signed_blob(&blob[..blob.len() - 1], &sig, &public).is_err());
    bad.push(0);
    assert!(verify_signed_blob(&bad, &sig, &public).is_err());
}

#[test]
fn sampled_flips_in_a_larger_blob_are_refused() {
    let (blob, sig, public) = signed(&cap(), 6, 2);
    let blob = blob.as_bytes();
    let mut rng = Rng::new(7);
    let mut bad = blob.to_vec();
    // The header and table in full, then positions drawn over the whole blob, the last byte.
    let sampled: Vec<usize> = (0..256)
        .chain((0..256).map(|_| rng.below(blob.len())))
        .chain([blob.len() - 1])
        .collect();
    for at in sampled {
        let flip = 1u8 << rng.below(8);
        assert_flip_refused(&mut bad, at, flip, &sig, &public);
    }
}

#[test]
fn another_blobs_signature_another_key_and_a_truncated_signature_are_refused() {
    let k = key(3);
    let public = k.verifying_key().to_bytes();
    let blob = random_blob(&cap(), 8, 0.0);
    let other = random_blob(&cap(), 9, 0.0);
    let (blob, other) = (blob.as_bytes(), other.as_bytes());
    let sig = sign(blob, &k);
    // A valid signature, by the right key, over another blob.
    let other_sig = sign(other, &k);
    assert_eq!(verify_signed_blob(other, &other_sig, &public), Ok(()));
    assert_eq!(
        verify_signed_blob(blob, &other_sig, &public),
        Err(SignatureError::Invalid)
    );
    // The right blob signed by another key.
    assert_eq!(
        verify_signed_blob(blob, &sign(blob, &key(4)), &public),
        Err(SignatureError::Invalid)
    );
    // Truncated (every length short of 64), or padded.
    for n in 0..SIGNATURE_LEN {
        assert_eq!(
            verify_signed_blob(blob, &sig[..n], &public),
            Err(SignatureError::WrongLength { got: n })
        );
    }
    let mut long = sig.to_vec();
    long.push(0);
    assert_eq!(
        verify_signed_blob(blob, &long, &public),
        Err(SignatureError::WrongLength { got: 65 })
    );
    // Any bit of the signature flipped.
    for bit in 0..8 * SIGNATURE_LEN {
        let mut s = sig;
        s[bit / 8] ^= 1 << (bit % 8);
        assert!(verify_signed_blob(blob, &s, &public).is_err(), "bit {bit}");
    }
    // The blob's own bytes, unsigned by the context: not a signature of it.
    let raw = k.sign(blob).to_bytes();
    assert_eq!(
        verify_signed_blob(blob, &raw, &public),
        Err(SignatureError::Invalid)
    );
}

#[test]
fn a_public_key_that_is_no_curve_point_is_a_build_error() {
    let blob = random_blob(&tiny(), 5, 0.0);
    let sig = sign(blob.as_bytes(), &key(1));
    // About half of all y coordinates have no point; one of these is among them.
    let refused = (0..=255u8)
        .map(|b| verify_signed_blob(blob.as_bytes(), &sig, &[b; 32]))
        .filter(|r| *r == Err(SignatureError::BadPublicKey))
        .count();
    assert!(refused > 0);
}
