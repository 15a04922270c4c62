//! Read-only views into a step's stages, for the host's parity tools (`policy-tools verify`
//! compares each stage with the trainer's and names the first one that drifts): the encoder
//! inputs the next step would use, and the projector's output left in the scratch by the last
//! step. Nothing here changes an episode or a model.

use crate::episode::{Episode, Odometry};
use crate::error::StepError;
use crate::model::Model;
use crate::sizing::ScratchLayout;

/// What the state encoders receive at a step (the trainer's `odom_input` and `goal_input`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EncoderInputs {
    /// Pose relative to the episode origin (x, y, theta), then v, w.
    pub odom: [f32; 5],
    /// The goal relative to the origin: distance, cos, sin.
    pub goal: [f32; 3],
    /// Whether the reset near the goal fires at this step.
    pub reset: bool,
}

impl Episode<'_> {
    /// The encoder inputs a step at `odom` would use, computed by the same rules as the step
    /// (including a reset near the goal), without changing the episode.
    pub fn encoder_inputs(&self, odom: &Odometry) -> Result<EncoderInputs, StepError> {
        let plan = self.plan(odom)?;
        Ok(EncoderInputs {
            odom: plan.odom_input,
            goal: plan.goal_input,
            reset: plan.reset,
        })
    }
}

impl Model<'_> {
    /// The projector's output (`visual_dim` values, after its final linear layer) that the last step run in `scratch` computed; `None` when `scratch` is
    /// smaller than [`Model::requirements`] asks. Meaningful only right after a successful
    /// step with that scratch.
    pub fn last_visual<'s>(&self, scratch: &'s [f32]) -> Option<&'s [f32]> {
        scratch.get(ScratchLayout::new(&self.config).visual)
    }
}
