//! Which feature chunks belong together. Chunks must arrive in order, exactly once: the
//! streaming projector folds each token into running accumulators, so a chunk cannot be put
//! back later. A frame with a missing, duplicated, out-of-order or inconsistent chunk is
//! therefore dropped whole, and its remaining chunks are ignored.

pub use crate::wire::DropReason;
use crate::wire::FeatureChunk;

/// What to do with a chunk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// Push it into the frame in progress (starting one if `first`); `last` completes it.
    Push { first: bool, last: bool },
    /// The frame in progress (`frame`) is dropped, and so is this chunk.
    Drop { frame: u32, reason: DropReason },
    /// Part of a frame already dropped (or never started): ignore.
    Orphan,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct InProgress {
    frame: u32,
    next: u16,
    count: u16,
}

/// The frame being assembled, if any.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Reassembly {
    current: Option<InProgress>,
}

impl Reassembly {
    pub const fn new() -> Self {
        Reassembly { current: None }
    }

    /// The frame in progress.
    pub fn in_progress(&self) -> Option<u32> {
        self.current.map(|c| c.frame)
    }

    /// Abandons the frame in progress; returns its id.
    pub fn abort(&mut self) -> Option<u32> {
        self.current.take().map(|c| c.frame)
    }

    /// Decides about `chunk` (already validated: `index < count`). A chunk 0 while another
    /// frame is in progress must be preceded by [`Self::abort`]: the caller decides, because it
    /// also has to renew the projector's workspace.
    pub fn on_chunk(&mut self, chunk: &FeatureChunk<'_>) -> Verdict {
        let last = chunk.index + 1 == chunk.count;
        match self.current {
            None if chunk.index == 0 => {
                self.current = (!last).then_some(InProgress {
                    frame: chunk.frame,
                    next: 1,
                    count: chunk.count,
                });
                Verdict::Push { first: true, last }
            }
            None => Verdict::Orphan,
            Some(p) if p.frame != chunk.frame => {
                // Chunk 0 of a new frame was handled by the caller; anything else of another
                // frame means this one's tail is lost.
                self.current = None;
                Verdict::Drop {
                    frame: p.frame,
                    reason: DropReason::MissingChunk,
                }
            }
            Some(p) => {
                let reason = if p.count != chunk.count {
                    DropReason::Inconsistent
                } else if chunk.index < p.next {
                    DropReason::DuplicateChunk
                } else if chunk.index > p.next {
                    DropReason::MissingChunk
                } else {
                    self.current = (!last).then_some(InProgress {
                        next: p.next + 1,
                        ..p
                    });
                    return Verdict::Push { first: false, last };
                };
                self.current = None;
                Verdict::Drop {
                    frame: p.frame,
                    reason,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::vec::Vec;

    use super::*;

    fn push(first: bool, last: bool) -> Verdict {
        Verdict::Push { first, last }
    }

    fn dropped(frame: u32, reason: DropReason) -> Verdict {
        Verdict::Drop { frame, reason }
    }

    fn chunk(frame: u32, index: u16, count: u16) -> FeatureChunk<'static> {
        FeatureChunk {
            frame,
            index,
            count,
            data: &[0, 0],
        }
    }

    /// Feeds `(frame, index, count, what it must decide)` in order to `r`.
    fn check(r: &mut Reassembly, steps: &[(u32, u16, u16, Verdict)]) {
        for (k, &(frame, index, count, want)) in steps.iter().enumerate() {
            let got = r.on_chunk(&chunk(frame, index, count));
            assert_eq!(got, want, "step {k}: chunk {index}/{count} of {frame}");
        }
    }

    #[test]
    fn in_order_chunks_complete_a_frame() {
        let mut r = Reassembly::new();
        let got: Vec<Verdict> = [(7, 0, 3), (7, 1, 3), (7, 2, 3), (8, 0, 1)]
            .iter()
            .map(|&(frame, index, count)| r.on_chunk(&chunk(frame, index, count)))
            .collect();
        // A one-chunk frame (8) starts and ends at once.
        let (first, middle, last) = (push(true, false), push(false, false), push(false, true));
        assert_eq!(got, [first, middle, last, push(true, true)]);
        assert_eq!(r.in_progress(), None);
    }

    #[test]
    fn gaps_duplicates_and_strays_drop_the_frame() {
        use DropReason::{DuplicateChunk, Inconsistent, MissingChunk};
        let mut r = Reassembly::new();
        check(
            &mut r,
            &[
                (1, 0, 4, push(true, false)),
                (1, 2, 4, dropped(1, MissingChunk)),
                (1, 3, 4, Verdict::Orphan),
                (2, 0, 4, push(true, false)),
                (2, 1, 4, push(false, false)),
                (2, 1, 4, dropped(2, DuplicateChunk)),
                (3, 0, 4, push(true, false)),
                (3, 1, 5, dropped(3, Inconsistent)),
                (4, 0, 4, push(true, false)),
                (5, 1, 4, dropped(4, MissingChunk)),
                (5, 2, 4, Verdict::Orphan),
            ],
        );
        assert_eq!(r.in_progress(), None);
        // What the caller abandons is gone: its next chunk is an orphan.
        check(&mut r, &[(6, 0, 2, push(true, false))]);
        assert_eq!(
            (r.in_progress(), r.abort(), r.in_progress()),
            (Some(6), Some(6), None)
        );
        check(&mut r, &[(6, 1, 2, Verdict::Orphan)]);
    }
}
