//! A blob loaded at run time (from a file, a socket, a test), held so its tensors can be read
//! in place: the heap twin of [`AlignedBlob`](crate::AlignedBlob).

use core::fmt;
use std::vec::Vec;

/// Bytes in u64 words, so the base is 8-aligned (more than the 4 [`Model::from_bytes`] needs),
/// with the true byte length beside them: the zero padding of the last word is never part of
/// [`as_bytes`](Self::as_bytes).
///
/// [`Model::from_bytes`]: crate::Model::from_bytes
#[derive(Clone, Default, PartialEq, Eq)]
pub struct AlignedBuf {
    words: Vec<u64>,
    len: usize,
}

impl AlignedBuf {
    /// Copies `bytes` into a fresh aligned buffer.
    pub fn from_bytes(bytes: &[u8]) -> Self {
        let mut words = std::vec![0u64; bytes.len().div_ceil(8)];
        let dst: &mut [u8] = bytemuck::cast_slice_mut(&mut words);
        if let Some(dst) = dst.get_mut(..bytes.len()) {
            dst.copy_from_slice(bytes);
        }
        AlignedBuf {
            words,
            len: bytes.len(),
        }
    }

    pub fn as_bytes(&self) -> &[u8] {
        let all: &[u8] = bytemuck::cast_slice(&self.words);
        all.get(..self.len).unwrap_or(all)
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl AsRef<[u8]> for AlignedBuf {
    fn as_ref(&self) -> &[u8] {
        self.as_bytes()
    }
}

/// The length only: a blob is megabytes of weights.
impl fmt::Debug for AlignedBuf {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("AlignedBuf")
            .field("len", &self.len)
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::AlignedBuf;

    #[test]
    fn keeps_the_bytes_and_the_alignment() {
        for n in [0usize, 1, 7, 8, 9, 63, 64, 65, 1000] {
            let bytes: std::vec::Vec<u8> = (0..n).map(|i| (i * 37 + 11) as u8).collect();
            let buf = AlignedBuf::from_bytes(&bytes);
            assert_eq!(buf.as_bytes(), &bytes[..], "length {n}");
            assert_eq!(buf.len(), n);
            assert!(
                (buf.as_bytes().as_ptr() as usize).is_multiple_of(8),
                "length {n}"
            );
        }
    }
}
