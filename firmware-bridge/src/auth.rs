//! The authenticated link (feature `auth-link`): a pre-shared key and a per-packet tag, for
//! links that leave the robot's body. The frame CRC catches noise; anyone on a cable or a
//! radio can compute a CRC, but not this tag.
//!
//! A tagged downlink packet, before COBS:
//!
//! ```text
//! +-----------+------------------+-------------------+-----------+
//! | seq u32le | postcard message | tag (16 bytes)    | crc32 le  |
//! +-----------+------------------+-------------------+-----------+
//! tag = HMAC-SHA256(key, "navpolicy downlink v1" | session u32le | seq | message)[..16]
//! v2 (keyed at boot): HMAC-SHA256(key, "navpolicy downlink v2" | boot u32le | session u32le
//!                                 | seq | message)[..16]
//! ```
//!
//! The tag binds a packet to its session and its seq, so the receiver's rules make replays
//! useless: within a session a seq must be newer than the last one accepted, a packet of
//! another session fails its tag, and a Hello must open a session newer than the last one
//! (the host numbers sessions with a boot counter; the controller can keep the last one across
//! its own restarts with [`crate::link::Receiver::set_link_key`]).
//!
//! A controller that cannot keep its last session across a restart (no backup RAM, or a
//! write per session it cannot afford) accepts a replayed recording of an older session
//! after the restart. Tag v2 closes that: the controller contributes its boot counter (kept
//! in the trusted record, incremented and written at every boot before the link opens:
//! `update::boot`), announces it in an [`crate::wire::Challenge`], and every tag binds it
//! ([`crate::link::Receiver::set_link_key_at_boot`]). A recording of an earlier boot fails its
//! tags; within one boot the session and seq rules above still hold.

use hmac::digest::KeyInit;
use hmac::{Hmac, Mac};
use sha2::Sha256;

/// Bytes of the pre-shared key.
pub const KEY_LEN: usize = 32;
/// Bytes of the tag: HMAC-SHA256 truncated to 128 bits (RFC 2104 section 5).
pub const TAG_LEN: usize = 16;
/// What every tagged message starts with.
const CONTEXT: &[u8] = b"navpolicy downlink v1";
/// What every tag bound to a boot counter starts with.
const CONTEXT_AT_BOOT: &[u8] = b"navpolicy downlink v2";

/// The pre-shared key, the same on host and controller.
#[derive(Clone)]
pub struct LinkKey([u8; KEY_LEN]);

impl LinkKey {
    pub const fn new(bytes: [u8; KEY_LEN]) -> Self {
        LinkKey(bytes)
    }

    fn mac(&self, boot: Option<u32>, session: u32, body: &[u8]) -> Hmac<Sha256> {
        // HMAC pads a key shorter than the hash's block with zeros: passing the padded block
        // is the same MAC, and this constructor cannot fail.
        let mut block = [0u8; 64];
        block[..KEY_LEN].copy_from_slice(&self.0);
        let mut mac = <Hmac<Sha256> as KeyInit>::new(&block.into());
        match boot {
            None => mac.update(CONTEXT),
            Some(b) => {
                mac.update(CONTEXT_AT_BOOT);
                mac.update(&b.to_le_bytes());
            }
        }
        mac.update(&session.to_le_bytes());
        mac.update(body);
        mac
    }

    /// The tag of `body` (seq and message) in `session`.
    pub fn tag(&self, session: u32, body: &[u8]) -> [u8; TAG_LEN] {
        self.tag_at(None, session, body)
    }

    /// The tag of `body` in `session`, bound to the controller's `boot` counter (v2) if given.
    pub fn tag_at(&self, boot: Option<u32>, session: u32, body: &[u8]) -> [u8; TAG_LEN] {
        let full = self.mac(boot, session, body).finalize().into_bytes();
        let mut tag = [0u8; TAG_LEN];
        tag.copy_from_slice(full.get(..TAG_LEN).unwrap_or(&[0; TAG_LEN]));
        tag
    }

    /// Whether `tag` is `body`'s in `session`, compared in constant time.
    pub fn verify(&self, session: u32, body: &[u8], tag: &[u8]) -> bool {
        self.verify_at(None, session, body, tag)
    }

    /// [`Self::verify`] for a tag bound to `boot` (v2) if given.
    pub fn verify_at(&self, boot: Option<u32>, session: u32, body: &[u8], tag: &[u8]) -> bool {
        tag.len() == TAG_LEN
            && self
                .mac(boot, session, body)
                .verify_truncated_left(tag)
                .is_ok()
    }
}

/// Redacted: a key never reaches a log.
impl core::fmt::Debug for LinkKey {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("LinkKey(..)")
    }
}
