//! A step split over two cores. The GRU's hidden-to-hidden products `W_hh h + b_hh` depend
//! only on the previous hidden state, not on the frame: a second core can compute them (a
//! third of the paper agent's weights) while the first runs the projector, and the first
//! then finishes the step with them. Results are bit-identical to [`Model::step`]: the same
//! kernels on the same inputs, only on another core.
//!
//! policy-core starts no thread: the caller supplies the second core, with disjoint borrows
//! (the second core reads the model and the episode and writes its own products buffer; the
//! first owns the scratch). On the host:
//!
//! ```no_run
//! # fn demo(model: &policy_core::Model<'_>, episode: &mut policy_core::Episode<'_>,
//! #         frame: &[f32], odom: &policy_core::Odometry) -> Result<(), policy_core::StepError> {
//! use policy_core::Features;
//! let req = model.requirements();
//! let (mut scratch, mut products) = (vec![0.0; req.scratch_f32], vec![0.0; req.products_f32]);
//! let (products, projected) = std::thread::scope(|s| {
//!     let second = s.spawn(|| model.hidden_products(episode, odom, &mut products));
//!     let projected = model.project(&mut scratch, Features::F32(frame));
//!     (second.join().expect("no panic in policy-core"), projected)
//! });
//! let out = projected?.step_with(episode, odom, &products?)?;
//! # Ok(()) }
//! ```
//!
//! On a dual-core MCU or under an RTOS the second core runs [`Model::hidden_products`] the
//! same way, while the first streams the frame in through [`Model::begin_frame`].

use crate::episode::{Episode, Odometry};
use crate::error::StepError;
use crate::model::Model;
use crate::recurrent::{
    hidden_product, run_from_bottleneck, HiddenProducts, ProductsKey, StepOutput,
};
use crate::step::Projected;

impl Model<'_> {
    /// The second core's half of the next step at `odom`: `W_hh h + b_hh` of every layer
    /// into `out` ([`crate::Requirements::products_f32`] values). Reads the episode, changes
    /// nothing; refuses what the step would refuse (no episode, non-finite odometry).
    pub fn hidden_products<'p>(
        &self,
        episode: &Episode<'_>,
        odom: &Odometry,
        out: &'p mut [f32],
    ) -> Result<HiddenProducts<'p>, StepError> {
        let c = &self.config;
        let (h, layers) = (c.hidden_size, c.num_layers);
        let needed = layers * 3 * h;
        if out.len() < needed {
            return Err(StepError::BufferTooSmall {
                buffer: "hidden products",
                needed,
                got: out.len(),
            });
        }
        let out = &mut out[..needed];
        let plan = episode.plan(odom)?;
        let previous = episode.hidden_for(&plan);
        for (layer, gh) in out.chunks_exact_mut(3 * h).enumerate() {
            let h_prev = previous.map(|p| &p[layer * h..(layer + 1) * h]);
            hidden_product(&self.gru[layer], h_prev, gh);
        }
        Ok(HiddenProducts {
            gates: out,
            key: ProductsKey::of(self, episode, &plan),
        })
    }
}

impl Projected<'_, '_> {
    /// Finishes the step with products the second core computed ([`Model::hidden_products`]):
    /// the same output and hidden state as [`Projected::step`]. Products computed for another
    /// blob, episode, hidden state or reset decision are not used but computed again here:
    /// the result stays right, only the second core's work is lost.
    pub fn step_with(
        self,
        episode: &mut Episode<'_>,
        odom: &Odometry,
        products: &HiddenProducts<'_>,
    ) -> Result<StepOutput, StepError> {
        let (model, scratch) = self.into_parts();
        run_from_bottleneck(model, scratch, episode, odom, Some(products))
    }
}
