//! COBS framing: every packet is COBS-encoded so it holds no zero byte, and a single `0x00`
//! ends it. A receiver that joins mid-stream, or loses bytes, resynchronises at the next zero.
//! COBS only finds boundaries; [`crate::crc`] finds corruption.
//!
//! [`Accumulator`] collects a stream's bytes into one fixed buffer (a `heapless::Vec`) and
//! decodes each frame in place when its delimiter arrives, so a frame never needs a second
//! copy.

use core::fmt;

use heapless::Vec;

/// The frame delimiter.
pub const DELIMITER: u8 = 0x00;

/// Worst-case COBS output for `n` input bytes (one overhead byte per 254, plus the first code
/// byte), without the delimiter.
pub const fn max_encoded_len(n: usize) -> usize {
    n + n / 254 + 1
}

/// Why a frame could not be framed or unframed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FramingError {
    /// The output buffer cannot hold the encoded frame.
    OutputTooSmall { needed: usize, got: usize },
    /// A frame grew past the accumulator's capacity before its delimiter; it was discarded.
    Overflow { capacity: usize },
    /// A COBS code byte points past the end of the frame (byte offset of that code).
    Truncated { offset: usize },
    /// A zero byte inside a frame (cannot happen on a clean link; offset within the frame).
    UnexpectedZero { offset: usize },
}

impl fmt::Display for FramingError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FramingError::OutputTooSmall { needed, got } => {
                write!(f, "encoded frame needs {needed} bytes, buffer holds {got}")
            }
            FramingError::Overflow { capacity } => {
                write!(f, "frame exceeded the {capacity}-byte receive buffer")
            }
            FramingError::Truncated { offset } => {
                write!(
                    f,
                    "COBS code at byte {offset} runs past the end of the frame"
                )
            }
            FramingError::UnexpectedZero { offset } => {
                write!(f, "zero byte at offset {offset} inside a COBS frame")
            }
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for FramingError {}

/// COBS-encodes `src` into `dst` and appends the delimiter. Returns the bytes written.
pub fn encode(src: &[u8], dst: &mut [u8]) -> Result<usize, FramingError> {
    let needed = max_encoded_len(src.len()) + 1;
    if dst.len() < needed {
        return Err(FramingError::OutputTooSmall {
            needed,
            got: dst.len(),
        });
    }
    // From here every index is below `needed`, which `dst` holds.
    let mut code_at = 0;
    let mut out = 1;
    let mut code: u8 = 1;
    for &b in src {
        if b == 0 {
            dst[code_at] = code;
            code_at = out;
            out += 1;
            code = 1;
        } else {
            dst[out] = b;
            out += 1;
            code += 1;
            if code == 0xFF {
                dst[code_at] = code;
                code_at = out;
                out += 1;
                code = 1;
            }
        }
    }
    dst[code_at] = code;
    dst[out] = DELIMITER;
    Ok(out + 1)
}

/// Decodes one COBS frame (without its delimiter) in place; returns the decoded length.
/// Never panics: every access is checked, and the write cursor never passes the read cursor.
pub fn decode_in_place(buf: &mut [u8]) -> Result<usize, FramingError> {
    let len = buf.len();
    let mut read = 0;
    let mut write = 0;
    while read < len {
        let code_offset = read;
        let code = buf.get(read).copied().unwrap_or(0);
        if code == 0 {
            return Err(FramingError::UnexpectedZero { offset: read });
        }
        read += 1;
        let run = usize::from(code) - 1;
        if read + run > len {
            return Err(FramingError::Truncated {
                offset: code_offset,
            });
        }
        for _ in 0..run {
            let b = buf.get(read).copied().unwrap_or(0);
            if b == 0 {
                return Err(FramingError::UnexpectedZero { offset: read });
            }
            if let Some(slot) = buf.get_mut(write) {
                *slot = b;
            }
            read += 1;
            write += 1;
        }
        // A code below 0xFF stands for a zero after its run, except at the very end.
        if code != 0xFF && read < len {
            if let Some(slot) = buf.get_mut(write) {
                *slot = 0;
            }
            write += 1;
        }
    }
    Ok(write)
}

/// What one [`Accumulator::feed`] call found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fed {
    /// All input consumed, no frame ended.
    Pending,
    /// A frame ended and decoded; read it with [`Accumulator::frame`] before feeding again.
    Frame,
    /// A frame ended but was unusable; it was discarded.
    Error(FramingError),
}

/// Collects COBS-framed bytes into a fixed buffer of `N` bytes (the largest encoded frame).
///
/// Hand-written rather than postcard's `CobsAccumulator`, which decodes straight into a serde
/// value: a packet here is `seq | message | crc`, so the raw decoded bytes must be checked
/// (CRC, then seq) before the message is parsed, framing errors must be told apart from CRC
/// and parse errors for the link counters, empty frames (back-to-back delimiters) are not
/// errors, and after an overflow the rest of the oversized frame is skipped up to its
/// delimiter instead of being read as the start of a new one.
pub struct Accumulator<const N: usize> {
    /// The frame so far; after a frame is decoded, the decoded bytes until the next feed.
    buf: Vec<u8, N>,
    overflowed: bool,
    /// `buf` holds a decoded frame.
    ready: bool,
}

impl<const N: usize> Default for Accumulator<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> Accumulator<N> {
    pub const fn new() -> Self {
        Accumulator {
            buf: Vec::new(),
            overflowed: false,
            ready: false,
        }
    }

    /// Feeds bytes until one frame ends (or the input runs out). Returns the bytes consumed and
    /// what happened; the caller feeds the rest afterwards.
    pub fn feed(&mut self, input: &[u8]) -> (usize, Fed) {
        if core::mem::take(&mut self.ready) {
            self.buf.clear();
        }
        for (i, &b) in input.iter().enumerate() {
            if b != DELIMITER {
                if !self.overflowed && self.buf.push(b).is_err() {
                    self.overflowed = true;
                }
                continue;
            }
            if core::mem::take(&mut self.overflowed) {
                self.buf.clear();
                return (i + 1, Fed::Error(FramingError::Overflow { capacity: N }));
            }
            if self.buf.is_empty() {
                // Back-to-back delimiters: a sender may flush with one; not a frame.
                continue;
            }
            return match decode_in_place(&mut self.buf) {
                Ok(n) => {
                    self.buf.truncate(n);
                    self.ready = true;
                    (i + 1, Fed::Frame)
                }
                Err(e) => {
                    self.buf.clear();
                    (i + 1, Fed::Error(e))
                }
            };
        }
        (input.len(), Fed::Pending)
    }

    /// The frame decoded by the last `feed` that returned [`Fed::Frame`].
    pub fn frame(&self) -> Option<&[u8]> {
        self.ready.then_some(self.buf.as_slice())
    }

    /// Drops any partial frame (e.g. after a link reset).
    pub fn clear(&mut self) {
        self.buf.clear();
        self.overflowed = false;
        self.ready = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn roundtrip(src: &[u8]) {
        let mut enc = [0u8; 2048];
        let n = encode(src, &mut enc).unwrap();
        assert_eq!(enc[n - 1], 0);
        assert!(!enc[..n - 1].contains(&0));
        assert!(n - 1 <= max_encoded_len(src.len()));
        let mut acc = Accumulator::<2048>::new();
        assert_eq!(acc.feed(&enc[..n]), (n, Fed::Frame));
        assert_eq!(acc.frame().unwrap(), src);
    }

    #[test]
    fn cobs_roundtrips_edge_cases() {
        roundtrip(&[]);
        roundtrip(&[0]);
        roundtrip(&[0, 0]);
        roundtrip(&[1, 2, 3]);
        roundtrip(&[1; 253]);
        roundtrip(&[1; 254]);
        roundtrip(&[1; 255]);
        roundtrip(&[1; 600]);
        let mixed: [u8; 1000] = core::array::from_fn(|i| (i % 7) as u8);
        roundtrip(&mixed);
    }

    #[test]
    fn accumulator_discards_oversized_frames_and_resyncs() {
        let mut acc = Accumulator::<8>::new();
        let (n, fed) = acc.feed(&[1; 20]);
        assert_eq!((n, fed), (20, Fed::Pending));
        assert_eq!(
            acc.feed(&[1, 0]),
            (2, Fed::Error(FramingError::Overflow { capacity: 8 }))
        );
        // The next frame is clean.
        assert_eq!(acc.feed(&[3, 7, 8, 0]), (4, Fed::Frame));
        assert_eq!(acc.frame().unwrap(), &[7, 8]);
    }

    #[test]
    fn decode_rejects_truncated_codes() {
        let mut buf = [5, 1, 2];
        assert_eq!(
            decode_in_place(&mut buf),
            Err(FramingError::Truncated { offset: 0 })
        );
    }
}
