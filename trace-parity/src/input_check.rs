//! The trainer's encoder inputs (`odom_input`, `goal_input` of the trace) against the ones
//! policy-core computes from the raw odometry and goal, step by step: the replay feeds only the
//! raw values, so a trace whose recorded inputs disagree (zeroed, re-anchored differently, in
//! another frame) would otherwise pass unnoticed.

use policy_core::EncoderInputs;
use serde_json::{json, Value};

/// An element passes when `|ours - trainer| <= INPUT_TOL * (1 + |trainer|)`: both sides compute
/// in f32 (sin/cos of the origin's heading may differ in the last bits), so 1e-4 leaves room
/// for rounding and none for a different rule.
pub const INPUT_TOL: f64 = 1e-4;

/// Where the inputs first differed.
#[derive(Clone, Debug, PartialEq)]
pub struct InputDivergence {
    pub step: usize,
    /// `odom_input` or `goal_input`.
    pub input: &'static str,
    pub element: usize,
    pub ours: f32,
    pub trainer: f32,
}

/// The comparison over a whole trace.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct InputCheck {
    pub odom_max_abs: f64,
    pub goal_max_abs: f64,
    /// Steps with at least one element beyond [`INPUT_TOL`].
    pub diverging_steps: usize,
    pub first: Option<InputDivergence>,
}

impl InputCheck {
    /// Adds step `t`: policy-core's `ours` against the trainer's `odom` and `goal`.
    pub fn add(&mut self, t: usize, ours: &EncoderInputs, odom: &[f32; 5], goal: &[f32; 3]) {
        let mut diverged = false;
        let pairs = ours.odom.iter().zip(odom).map(|p| ("odom_input", p));
        let pairs = pairs.chain(ours.goal.iter().zip(goal).map(|p| ("goal_input", p)));
        for (i, (input, (&a, &b))) in pairs.enumerate() {
            let err = (a as f64 - b as f64).abs();
            let element = if i < 5 { i } else { i - 5 };
            if i < 5 {
                self.odom_max_abs = self.odom_max_abs.max(err);
            } else {
                self.goal_max_abs = self.goal_max_abs.max(err);
            }
            // A NaN error is a divergence too.
            if err.is_nan() || err > INPUT_TOL * (1.0 + (b as f64).abs()) {
                if !diverged && self.first.is_none() {
                    self.first = Some(InputDivergence {
                        step: t,
                        input,
                        element,
                        ours: a,
                        trainer: b,
                    });
                }
                diverged = true;
            }
        }
        if diverged {
            self.diverging_steps += 1;
        }
    }

    /// One line for the report: where the inputs first differ, or that they agree.
    pub fn summary(&self) -> String {
        match &self.first {
            Some(d) => format!(
                "encoder inputs: first diverging step {} ({}[{}]: ours {}, trainer {}); {} steps differ",
                d.step, d.input, d.element, d.ours, d.trainer, self.diverging_steps
            ),
            None => format!(
                "encoder inputs: agree at every step (odom_input max abs {:.2e}, goal_input {:.2e})",
                self.odom_max_abs, self.goal_max_abs
            ),
        }
    }

    pub fn json(&self) -> Value {
        json!({
            "odom_input_max_abs": self.odom_max_abs, "goal_input_max_abs": self.goal_max_abs,
            "tolerance": INPUT_TOL, "diverging_steps": self.diverging_steps,
            "first_diverging": self.first.as_ref().map(|d| json!({"step": d.step, "input": d.input,
                "element": d.element, "ours": d.ours, "trainer": d.trainer})),
        })
    }
}
