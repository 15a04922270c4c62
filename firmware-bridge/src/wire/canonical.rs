//! One byte string per message. postcard decodes an over-long varint (`0x80 0x00` for 0, in a
//! variant tag, an integer field or a length) as the value it spells, so without this check
//! two byte strings would carry one message under one seq, with two CRCs and, on the
//! authenticated link, two tags. The link's identity of a packet is its bytes: what the tag
//! covers, what a replay or dedup by digest compares, what a session recording and `hil`'s
//! byte-for-byte replay hold. A decoded message is therefore re-encoded against its input,
//! byte by byte and without a buffer, and any difference is refused.

use postcard::ser_flavors::Flavor;
use serde::Serialize;

/// A postcard output that compares what it is given with `expected` instead of storing it,
/// and stops the serializer at the first byte that differs. `at` counts the bytes that
/// matched; it lives outside because postcard drops the flavor when serializing fails.
struct Compare<'a, 'b> {
    expected: &'a [u8],
    at: &'b mut usize,
}

impl Flavor for Compare<'_, '_> {
    /// Whether input was left over after the encoding ended.
    type Output = bool;

    fn try_extend(&mut self, data: &[u8]) -> postcard::Result<()> {
        let same = self
            .expected
            .iter()
            .zip(data)
            .take_while(|(a, b)| a == b)
            .count();
        *self.at += same;
        self.expected = self.expected.get(same..).unwrap_or(&[]);
        if same < data.len() {
            return Err(postcard::Error::SerializeBufferFull);
        }
        Ok(())
    }

    fn try_push(&mut self, data: u8) -> postcard::Result<()> {
        self.try_extend(&[data])
    }

    fn finalize(self) -> postcard::Result<bool> {
        Ok(!self.expected.is_empty())
    }
}

/// The offset of the first byte where `bytes` differs from `value`'s postcard encoding (its
/// length if `bytes` is longer), or `None` when `bytes` is exactly that encoding.
pub(super) fn first_difference<T: Serialize>(value: &T, bytes: &[u8]) -> Option<usize> {
    let mut at = 0;
    let compare = Compare {
        expected: bytes,
        at: &mut at,
    };
    match postcard::serialize_with_flavor(value, compare) {
        Ok(false) => None,
        Ok(true) | Err(_) => Some(at),
    }
}
