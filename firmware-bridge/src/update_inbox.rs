//! The one update message (schema 8) the controller holds for its caller: the controller
//! owns the link but not the storage, so it copies an update message out of the receive
//! buffer into this fixed inbox and the caller (the firmware's loop, a test) takes it with
//! [`crate::Controller::take_update`] between polls and hands it to `update::Agent`. A
//! second update message while one waits is held in the receiver and handed out on the next
//! poll, so none is lost and the inbox is never overwritten. No allocation: 4 KiB and a few
//! words.

use crate::wire::{
    UpdateBegin, UpdateChunk, MAX_UPDATE_CHUNK_BYTES, UPDATE_METADATA_LEN, UPDATE_SIGNATURE_LEN,
};

/// An update message as the caller takes it, borrowed from the inbox.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UpdateMsg<'a> {
    Begin {
        metadata: &'a [u8],
        signature: &'a [u8],
    },
    Chunk {
        offset: u32,
        data: &'a [u8],
    },
    Finish,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Held {
    Empty,
    Begin,
    Chunk { offset: u32, len: usize },
    Finish,
}

const BEGIN_LEN: usize = UPDATE_METADATA_LEN + UPDATE_SIGNATURE_LEN;
const INBOX_BYTES: usize = if MAX_UPDATE_CHUNK_BYTES > BEGIN_LEN {
    MAX_UPDATE_CHUNK_BYTES
} else {
    BEGIN_LEN
};

pub(crate) struct UpdateInbox {
    held: Held,
    buf: [u8; INBOX_BYTES],
}

impl UpdateInbox {
    pub(crate) const fn new() -> Self {
        UpdateInbox {
            held: Held::Empty,
            buf: [0; INBOX_BYTES],
        }
    }

    pub(crate) fn is_full(&self) -> bool {
        self.held != Held::Empty
    }

    /// Copies a validated begin in (`parse` checked both lengths); false if full.
    /// Copies a validated begin in (`parse` checked both lengths); false if full.
    pub(crate) fn put_begin(&mut self, b: &UpdateBegin<'_>) -> bool {
        if self.is_full()
            || b.metadata.len() != UPDATE_METADATA_LEN
            || b.signature.len() != UPDATE_SIGNATURE_LEN
        {
            return false;
        }
        let (m, rest) = self.buf.split_at_mut(UPDATE_METADATA_LEN);
        m.copy_from_slice(b.metadata);
        if let Some(s) = rest.get_mut(..UPDATE_SIGNATURE_LEN) {
            s.copy_from_slice(b.signature);
        }
        self.held = Held::Begin;
        true
    }

    /// Copies a validated chunk in; false if full or too long.
    pub(crate) fn put_chunk(&mut self, c: &UpdateChunk<'_>) -> bool {
        if self.is_full() {
            return false;
        }
        let Some(dst) = self.buf.get_mut(..c.data.len()) else {
            return false;
        };
        dst.copy_from_slice(c.data);
        self.held = Held::Chunk {
            offset: c.offset,
            len: c.data.len(),
        };
        true
    }

    pub(crate) fn put_finish(&mut self) -> bool {
        if self.is_full() {
            return false;
        }
        self.held = Held::Finish;
        true
    }

    /// The message held, emptying the inbox.
    pub(crate) fn take(&mut self) -> Option<UpdateMsg<'_>> {
        let held = core::mem::replace(&mut self.held, Held::Empty);
        let buf = &self.buf;
        match held {
            Held::Empty => None,
            Held::Begin => Some(UpdateMsg::Begin {
                metadata: buf.get(..UPDATE_METADATA_LEN)?,
                signature: buf.get(UPDATE_METADATA_LEN..BEGIN_LEN)?,
            }),
            Held::Chunk { offset, len } => Some(UpdateMsg::Chunk {
                offset,
                data: buf.get(..len)?,
            }),
            Held::Finish => Some(UpdateMsg::Finish),
        }
    }
}
