//! What a config needs in RAM and flash, so firmware can size static buffers. The caller owns
//! every buffer; policy-core never allocates.

use core::ops::Range;

use crate::blob::blob_size;
use crate::config::Config;

/// Buffer sizes for one model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Requirements {
    /// f32 values of the scratch buffer a step works in.
    pub scratch_f32: usize,
    /// f32 values of the episode's hidden state (layers x H).
    pub hidden_f32: usize,
    /// f32 values of the second core's hidden-to-hidden products (layers x 3H), for a step
    /// split over two cores (`Model::hidden_products`).
    pub products_f32: usize,
    /// Bytes of the blob, for flash.
    pub blob_bytes: usize,
}

impl Requirements {
    pub fn for_config(c: &Config) -> Self {
        Requirements {
            scratch_f32: ScratchLayout::new(c).total,
            hidden_f32: c.num_layers * c.hidden_size,
            products_f32: c.num_layers * 3 * c.hidden_size,
            blob_bytes: blob_size(c).unwrap_or(usize::MAX),
        }
    }

    /// RAM a controller needs for one running episode: scratch plus hidden state.
    pub fn ram_bytes(&self) -> usize {
        4 * (self.scratch_f32 + self.hidden_f32)
    }
}

/// Where each working array lives inside the caller's scratch buffer.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct ScratchLayout {
    /// One token converted from f16.
    pub token: Range<usize>,
    /// The projector's output before its final linear layer.
    pub bottleneck: Range<usize>,
    /// Projector state while tokens stream in (online-softmax accumulators, SAP's Q, K, V).
    pub work: Range<usize>,
    pub visual: Range<usize>,
    pub gru_in: Range<usize>,
    pub gates_ih: Range<usize>,
    pub gates_hh: Range<usize>,
    /// The new hidden state, committed to the episode only when the whole step succeeded.
    pub new_hidden: Range<usize>,
    pub total: usize,
}

impl ScratchLayout {
    pub fn new(c: &Config) -> Self {
        let mut at = 0;
        let mut take = |n: usize| {
            let r = at..at + n;
            at += n;
            r
        };
        let h = c.hidden_size;
        let token = take(c.embed_dim);
        let bottleneck = take(c.bottleneck());
        let work = take(c.projector.work_len(c));
        let visual = take(c.visual_dim);
        let gru_in = take(c.gru_input());
        let gates_ih = take(3 * h);
        let gates_hh = take(3 * h);
        let new_hidden = take(c.num_layers * h);
        ScratchLayout {
            token,
            bottleneck,
            work,
            visual,
            gru_in,
            gates_ih,
            gates_hh,
            new_hidden,
            total: at,
        }
    }
}

/// The scratch buffer cut into its named parts.
pub(crate) struct Regions<'s> {
    pub token: &'s mut [f32],
    pub bottleneck: &'s mut [f32],
    pub work: &'s mut [f32],
    pub visual: &'s mut [f32],
    pub gru_in: &'s mut [f32],
    pub gates_ih: &'s mut [f32],
    pub gates_hh: &'s mut [f32],
    pub new_hidden: &'s mut [f32],
}

impl ScratchLayout {
    /// Splits `buf` (at least `total` long, checked by the caller) into its regions.
    pub fn split<'s>(&self, buf: &'s mut [f32]) -> Regions<'s> {
        let (token, rest) = buf.split_at_mut(self.token.len());
        let (bottleneck, rest) = rest.split_at_mut(self.bottleneck.len());
        let (work, rest) = rest.split_at_mut(self.work.len());
        let (visual, rest) = rest.split_at_mut(self.visual.len());
        let (gru_in, rest) = rest.split_at_mut(self.gru_in.len());
        let (gates_ih, rest) = rest.split_at_mut(self.gates_ih.len());
        let (gates_hh, rest) = rest.split_at_mut(self.gates_hh.len());
        let (new_hidden, _) = rest.split_at_mut(self.new_hidden.len());
        Regions {
            token,
            bottleneck,
            work,
            visual,
            gru_in,
            gates_ih,
            gates_hh,
            new_hidden,
        }
    }
}
