//! The receiving end of the link: framing, CRC, the schema handshake and sequence numbers.
//! What comes out is a validated, in-order, never-seen-before [`Downlink`] message; what the
//! messages mean is [`crate::control`]'s business.
//!
//! Rules:
//! - Nothing but a [`Hello`](crate::wire::Hello) is accepted until one with this schema
//!   version and this model's [`ModelId`] (SHA-256 of the blob) arrives (refusals are
//!   counted).
//! - Every Hello is checked for schema and model, also one of the open session; one that
//!   fails is refused (the controller raises the fault) and closes the link until a good
//!   Hello arrives.
//! - A Hello from a new `session` restarts sequence tracking at its seq; a repeated Hello of
//!   the current session must be newer like any other packet.
//! - Every other packet must carry a seq newer than the last accepted one (serial-number
//!   arithmetic, so it wraps): older or equal ones are duplicates or reordered and are
//!   dropped; a jump counts the skipped packets as lost.

use core::fmt;

use crate::framing::{Accumulator, Fed, FramingError};
use crate::identity::ModelId;
use crate::wire::{Downlink, LinkCounters, Packet, WireError, MAX_FRAME, SCHEMA_VERSION};

/// Why a packet was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LinkError {
    Framing(FramingError),
    Wire(WireError),
    SchemaMismatch {
        got: u16,
        expected: u16,
    },
    ModelMismatch {
        got: ModelId,
        expected: ModelId,
    },
    /// A packet other than Hello before the link was opened.
    NotOpen,
    /// Seq not newer than the last accepted one.
    StaleSeq {
        seq: u32,
        last: u32,
    },
    /// The packet's authentication tag does not verify (feature `auth-link`): forged,
    /// corrupted past its CRC, of another session, or from a host without the key.
    BadTag {
        seq: u32,
    },
    /// An authenticated Hello for a session not newer than the last one opened: a replay.
    StaleSession {
        session: u32,
        last: u32,
    },
}

impl fmt::Display for LinkError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LinkError::Framing(e) => write!(f, "framing: {e}"),
            LinkError::Wire(e) => write!(f, "packet: {e}"),
            LinkError::SchemaMismatch { got, expected } => {
                write!(f, "host speaks schema {got}, controller {expected}")
            }
            LinkError::ModelMismatch { got, expected } => write!(
                f,
                "host features are for model {got}, controller runs {expected}"
            ),
            LinkError::NotOpen => write!(f, "packet before the Hello handshake"),
            LinkError::BadTag { seq } => {
                write!(f, "packet seq {seq}: authentication tag does not verify")
            }
            LinkError::StaleSession { session, last } => write!(
                f,
                "hello for session {session}, not newer than the last opened {last} (replay)"
            ),
            LinkError::StaleSeq { seq, last } => {
                write!(
                    f,
                    "seq {seq} is not newer than {last} (duplicate or reordered)"
                )
            }
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for LinkError {}

/// What one [`Receiver::poll`] produced.
#[derive(Debug, PartialEq)]
pub enum Received<'a> {
    /// Input exhausted without a complete packet.
    Nothing,
    Message {
        seq: u32,
        msg: Downlink<'a>,
    },
    Refused(LinkError),
}

/// Link state: one receive buffer of [`MAX_FRAME`] bytes and a few words.
pub struct Receiver {
    acc: Accumulator<MAX_FRAME>,
    /// The last message is to be handed out again by the next poll.
    held: bool,
    state: State,
}

/// What decides whether a packet is accepted, apart from the receive buffer it lies in.
struct State {
    model_id: ModelId,
    session: Option<u32>,
    last_seq: u32,
    counters: LinkCounters,
    #[cfg(feature = "auth-link")]
    auth: Option<Auth>,
}

/// The pre-shared key, and the last session opened with it: a Hello must open a newer one.
#[cfg(feature = "auth-link")]
struct Auth {
    key: crate::auth::LinkKey,
    last_session: Option<u32>,
    /// The boot counter every tag binds (tag v2), if keyed at boot.
    boot: Option<u32>,
}

/// Whether `seq` is after `last` in wrapping serial-number order (RFC 1982).
fn newer(seq: u32, last: u32) -> bool {
    (seq.wrapping_sub(last) as i32) > 0
}

fn bump(c: &mut u32) {
    *c = c.wrapping_add(1);
}

impl Receiver {
    /// A closed link expecting a Hello for the model `model_id` ([`ModelId::of_model`]).
    pub const fn new(model_id: ModelId) -> Self {
        Receiver {
            acc: Accumulator::new(),
            held: false,
            state: State {
                model_id,
                session: None,
                last_seq: 0,
                counters: LinkCounters {
                    packets_ok: 0,
                    framing_errors: 0,
                    crc_errors: 0,
                    malformed: 0,
                    stale_or_duplicate: 0,
                    lost: 0,
                    refused_before_hello: 0,
                    bad_tags: 0,
                    frames_stepped: 0,
                    frames_dropped: 0,
                    decisions_missed: 0,
                    observations_superseded: 0,
                    observations_recovered: 0,
                },
                #[cfg(feature = "auth-link")]
                auth: None,
            },
        }
    }

    /// From now on, accepts only packets tagged with `key` ([`crate::auth`]), and only a Hello
    /// that opens a session newer than `last_session` (the last one this controller opened,
    /// if it kept it across a restart: see [`Self::last_session`]). Closes the link.
    #[cfg(feature = "auth-link")]
    pub fn set_link_key(&mut self, key: crate::auth::LinkKey, last_session: Option<u32>) {
        self.state.session = None;
        self.state.auth = Some(Auth {
            key,
            last_session,
            boot: None,
        });
    }

    /// From now on, accepts only packets whose tags bind `key` and this boot's counter
    /// (`boot`, written to the trusted record before the link opens: `update::boot`), so no
    /// packet recorded in another boot authenticates, whatever the last session was. Within
    /// the boot, sessions must still be newer than the last opened. Closes the link.
    #[cfg(feature = "auth-link")]
    pub fn set_link_key_at_boot(&mut self, key: crate::auth::LinkKey, boot: u32) {
        self.state.session = None;
        self.state.auth = Some(Auth {
            key,
            last_session: None,
            boot: Some(boot),
        });
    }

    /// The boot counter the tags bind, if keyed at boot: what the controller announces in a
    /// [`crate::wire::Challenge`].
    #[cfg(feature = "auth-link")]
    pub fn boot(&self) -> Option<u32> {
        self.state.auth.as_ref().and_then(|a| a.boot)
    }

    /// The last session opened with the link key, to keep across a restart.
    #[cfg(feature = "auth-link")]
    pub fn last_session(&self) -> Option<u32> {
        self.state.auth.as_ref().and_then(|a| a.last_session)
    }

    pub fn is_open(&self) -> bool {
        self.state.session.is_some()
    }

    pub fn counters(&self) -> &LinkCounters {
        &self.state.counters
    }

    /// Hands the last message out again on the next poll (its consumer was not ready for it).
    pub fn hold(&mut self) {
        self.held = true;
    }

    /// Consumes `input` up to the end of the next packet. Returns the bytes consumed and the
    /// outcome; call again with the rest.
    pub fn poll<'a>(&'a mut self, input: &[u8]) -> (usize, Received<'a>) {
        if core::mem::take(&mut self.held) && self.acc.frame().is_some() {
            // Already accepted once (seq, tag and handshake): only decode it again.
            let bytes = self.acc.frame().unwrap_or(&[]);
            let decoded = Packet::new_checked(bytes)
                .and_then(|p| self.state.untagged(p).map(|(p, _)| p))
                .and_then(|p| Downlink::parse(p.message()).map(|msg| (p.seq(), msg)));
            return match decoded {
                Ok((seq, msg)) => (0, Received::Message { seq, msg }),
                Err(_) => (0, Received::Nothing),
            };
        }
        let (used, fed) = self.acc.feed(input);
        let outcome = match fed {
            Fed::Pending => Received::Nothing,
            Fed::Error(e) => {
                bump(&mut self.state.counters.framing_errors);
                Received::Refused(LinkError::Framing(e))
            }
            Fed::Frame => match self.acc.frame() {
                Some(bytes) => self.state.accept(bytes),
                None => Received::Nothing,
            },
        };
        (used, outcome)
    }
}

impl State {
    /// The packet without its tag, and the tag (none on a link without a key).
    #[cfg(feature = "auth-link")]
    fn untagged<'a>(&self, p: Packet<'a>) -> Result<(Packet<'a>, &'a [u8]), WireError> {
        match self.auth {
            Some(_) => p.split_tag(),
            None => Ok((p, &[])),
        }
    }

    #[cfg(not(feature = "auth-link"))]
    fn untagged<'a>(&self, p: Packet<'a>) -> Result<(Packet<'a>, &'a [u8]), WireError> {
        Ok((p, &[]))
    }

    /// With a link key: whether `tag` is the packet's, in the session a Hello opens or the
    /// open one; a Hello must also open a session newer than the last. Without a key (or the
    /// `auth-link` feature), every packet passes.
    fn authenticate(
        &mut self,
        p: &Packet<'_>,
        msg: &Downlink<'_>,
        tag: &[u8],
    ) -> Result<(), LinkError> {
        #[cfg(feature = "auth-link")]
        if let Some(auth) = self.auth.as_ref() {
            let hello = match msg {
                Downlink::Hello(h) => Some(h.session),
                _ => None,
            };
            // A packet of no session yet cannot be checked; it is refused as before the Hello.
            if let Some(session) = hello.or(self.session) {
                if !auth.key.verify_at(auth.boot, session, p.body(), tag) {
                    bump(&mut self.counters.bad_tags);
                    warn!("bad tag on seq {}", p.seq());
                    return Err(LinkError::BadTag { seq: p.seq() });
                }
                if let (Some(s), Some(last)) = (hello, auth.last_session) {
                    if self.session != Some(s) && !newer(s, last) {
                        bump(&mut self.counters.stale_or_duplicate);
                        return Err(LinkError::StaleSession { session: s, last });
                    }
                }
            }
        }
        #[cfg(not(feature = "auth-link"))]
        let _ = (p, msg, tag);
        Ok(())
    }

    #[cfg(feature = "auth-link")]
    fn opened(&mut self, session: u32) {
        if let Some(auth) = self.auth.as_mut() {
            auth.last_session = Some(session);
        }
    }

    #[cfg(not(feature = "auth-link"))]
    fn opened(&mut self, _: u32) {}

    fn accept<'a>(&mut self, bytes: &'a [u8]) -> Received<'a> {
        let packet = match Packet::new_checked(bytes).and_then(|p| self.untagged(p)) {
            Ok(p) => p,
            Err(e) => {
                match e {
                    WireError::BadChecksum => bump(&mut self.counters.crc_errors),
                    _ => bump(&mut self.counters.malformed),
                }
                return Received::Refused(LinkError::Wire(e));
            }
        };
        let (packet, tag) = packet;
        let msg = match Downlink::parse(packet.message()) {
            Ok(m) => m,
            Err(e) => {
                bump(&mut self.counters.malformed);
                return Received::Refused(LinkError::Wire(e));
            }
        };
        // Before anything is acted on, a Hello's checks included: an unauthenticated Hello
        // must not even close the link.
        if let Err(e) = self.authenticate(&packet, &msg, tag) {
            return Received::Refused(e);
        }
        let seq = packet.seq();
        let fresh_session = match (&msg, self.session) {
            (Downlink::Hello(h), current) => {
                // Every Hello, also one of the open session: a host that now names another
                // schema or model computes its frames for something this controller is not.
                let refusal = if h.schema != SCHEMA_VERSION {
                    warn!("hello with schema {}", h.schema);
                    Some(LinkError::SchemaMismatch {
                        got: h.schema,
                        expected: SCHEMA_VERSION,
                    })
                } else if h.model_id != self.model_id {
                    Some(LinkError::ModelMismatch {
                        got: h.model_id,
                        expected: self.model_id,
                    })
                } else {
                    None
                };
                if let Some(e) = refusal {
                    bump(&mut self.counters.refused_before_hello);
                    // Whatever the host sends next is for that schema or model, not ours.
                    self.session = None;
                    return Received::Refused(e);
                }
                if current == Some(h.session) {
                    false
                } else {
                    self.session = Some(h.session);
                    self.opened(h.session);
                    info!("link open, session {}", h.session);
                    true
                }
            }
            (_, None) => {
                bump(&mut self.counters.refused_before_hello);
                return Received::Refused(LinkError::NotOpen);
            }
            _ => false,
        };
        if !fresh_session {
            if !newer(seq, self.last_seq) {
                bump(&mut self.counters.stale_or_duplicate);
                return Received::Refused(LinkError::StaleSeq {
                    seq,
                    last: self.last_seq,
                });
            }
            let skipped = seq.wrapping_sub(self.last_seq).wrapping_sub(1);
            self.counters.lost = self.counters.lost.wrapping_add(skipped);
        }
        self.last_seq = seq;
        bump(&mut self.counters.packets_ok);
        Received::Message { seq, msg }
    }
}
