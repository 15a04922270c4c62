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
    model_id: ModelId,
    session: Option<u32>,
    last_seq: u32,
    /// The last message is to be handed out again by the next poll.
    held: bool,
    counters: LinkCounters,
}

/// Whether `seq` is after `last` in wrapping serial-number order (RFC 1982).
fn newer(seq: u32, last: u32) -> bool {
    (seq.wrapping_sub(last) as i32) > 0
}

impl Receiver {
    /// A closed link expecting a Hello for the model `model_id` ([`ModelId::of_model`]).
    pub const fn new(model_id: ModelId) -> Self {
        Receiver {
            acc: Accumulator::new(),
            model_id,
            session: None,
            last_seq: 0,
            held: false,
            counters: LinkCounters {
                packets_ok: 0,
                framing_errors: 0,
                crc_errors: 0,
                malformed: 0,
                stale_or_duplicate: 0,
                lost: 0,
                refused_before_hello: 0,
                frames_stepped: 0,
                frames_dropped: 0,
            },
        }
    }

    pub fn is_open(&self) -> bool {
        self.session.is_some()
    }

    pub fn counters(&self) -> &LinkCounters {
        &self.counters
    }

    /// Hands the last message out again on the next poll (its consumer was not ready for it).
    pub fn hold(&mut self) {
        self.held = true;
    }

    /// Consumes `input` up to the end of the next packet. Returns the bytes consumed and the
    /// outcome; call again with the rest.
    pub fn poll<'a>(&'a mut self, input: &[u8]) -> (usize, Received<'a>) {
        if core::mem::take(&mut self.held) && self.acc.frame().is_some() {
            // Already accepted once (seq and handshake): only decode it again.
            let bytes = self.acc.frame().unwrap_or(&[]);
            return match Packet::new_checked(bytes) {
                Ok(p) => match Downlink::parse(p.message()) {
                    Ok(msg) => (0, Received::Message { seq: p.seq(), msg }),
                    Err(_) => (0, Received::Nothing),
                },
                Err(_) => (0, Received::Nothing),
            };
        }
        let (used, fed) = self.acc.feed(input);
        let outcome = match fed {
            Fed::Pending => Received::Nothing,
            Fed::Error(e) => {
                self.counters.framing_errors = self.counters.framing_errors.wrapping_add(1);
                Received::Refused(LinkError::Framing(e))
            }
            Fed::Frame => match self.acc.frame() {
                Some(bytes) => Self::accept(
                    bytes,
                    &self.model_id,
                    &mut self.session,
                    &mut self.last_seq,
                    &mut self.counters,
                ),
                None => Received::Nothing,
            },
        };
        (used, outcome)
    }

    fn accept<'a>(
        bytes: &'a [u8],
        model_id: &ModelId,
        session: &mut Option<u32>,
        last_seq: &mut u32,
        counters: &mut LinkCounters,
    ) -> Received<'a> {
        let bump = |c: &mut u32| *c = c.wrapping_add(1);
        let packet = match Packet::new_checked(bytes) {
            Ok(p) => p,
            Err(e) => {
                match e {
                    WireError::BadChecksum => bump(&mut counters.crc_errors),
                    _ => bump(&mut counters.malformed),
                }
                return Received::Refused(LinkError::Wire(e));
            }
        };
        let msg = match Downlink::parse(packet.message()) {
            Ok(m) => m,
            Err(e) => {
                bump(&mut counters.malformed);
                return Received::Refused(LinkError::Wire(e));
            }
        };
        let seq = packet.seq();
        let fresh_session = match (&msg, *session) {
            (Downlink::Hello(h), current) => {
                // Every Hello, also one of the open session: a host that now names another
                // schema or model computes its frames for something this controller is not.
                let refusal = if h.schema != SCHEMA_VERSION {
                    warn!("hello with schema {}", h.schema);
                    Some(LinkError::SchemaMismatch {
                        got: h.schema,
                        expected: SCHEMA_VERSION,
                    })
                } else if h.model_id != *model_id {
                    Some(LinkError::ModelMismatch {
                        got: h.model_id,
                        expected: *model_id,
                    })
                } else {
                    None
                };
                if let Some(e) = refusal {
                    bump(&mut counters.refused_before_hello);
                    // Whatever the host sends next is for that schema or model, not ours.
                    *session = None;
                    return Received::Refused(e);
                }
                if current == Some(h.session) {
                    false
                } else {
                    *session = Some(h.session);
                    info!("link open, session {}", h.session);
                    true
                }
            }
            (_, None) => {
                bump(&mut counters.refused_before_hello);
                return Received::Refused(LinkError::NotOpen);
            }
            _ => false,
        };
        if !fresh_session {
            if !newer(seq, *last_seq) {
                bump(&mut counters.stale_or_duplicate);
                return Received::Refused(LinkError::StaleSeq {
                    seq,
                    last: *last_seq,
                });
            }
            let skipped = seq.wrapping_sub(*last_seq).wrapping_sub(1);
            counters.lost = counters.lost.wrapping_add(skipped);
        }
        *last_seq = seq;
        bump(&mut counters.packets_ok);
        Received::Message { seq, msg }
    }
}
