//! The golden trace a bundle carries: a few steps of inputs and the trainer's outputs (from
//! `verify`'s trace), run on a newly installed model before it may drive (ST's
//! validate-on-target). A model that loads but computes something else (a wrong export, a
//! quantisation gone bad, a blob for another observation) fails here, not on the robot.
//!
//! Format, little-endian, f32 values:
//!
//! ```text
//! header (32 bytes): magic "NPGT" | version u8 = 1 | kind u8 | steps u16 | input_len u32
//!                    | num_actions u16 | reserved u16 | logit_tol f32 | goal r f32 | goal phi f32
//!                    | reserved u32
//! per step: odometry x, y, theta, v, w | input_len values | action u16 | num_actions logits
//! ```
//!
//! `kind` 0: the input is a bottleneck (`Model::step_bottleneck`, what a ViT agent's host
//! sends); 1: a whole observation (`Model::step` with f32 features: a lidar scan in metres).
//! The episode starts at the goal with its hidden state zero, as every episode does.

use policy_core::{Episode, Features, Model, Odometry, PolarGoal};

/// Bytes of the header.
pub const HEADER_LEN: usize = 32;
const MAGIC: &[u8; 4] = b"NPGT";
const VERSION: u8 = 1;

/// What the trace's steps feed the model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputKind {
    Bottleneck = 0,
    Observation = 1,
}

/// Why a golden trace did not pass.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TraceFailure {
    /// Not a trace of this format (magic, version, kind, length, a non-finite tolerance).
    Malformed,
    /// The trace is for another model's shape (input length or action count).
    WrongShape,
    /// The caller's buffers cannot hold the model's scratch, hidden state or the input.
    BuffersTooSmall,
    /// policy-core refused step `step` (its `StepErrorKind` code).
    StepRefused { step: u16, kind: u8 },
    /// Step `step` chose `got` where the trainer chose `expected`.
    ActionDiffers { step: u16, got: u16, expected: u16 },
    /// Step `step`'s logit `index` is further than the tolerance from the trainer's.
    LogitOutside { step: u16, index: u16 },
}

/// A parsed header and the steps behind it.
#[derive(Clone, Copy, Debug)]
pub struct Trace<'a> {
    pub kind: InputKind,
    pub steps: u16,
    pub input_len: usize,
    pub num_actions: usize,
    pub logit_tol: f32,
    pub goal: PolarGoal,
    body: &'a [u8],
}

fn u16_at(b: &[u8], at: usize) -> u16 {
    let mut w = [0u8; 2];
    if let Some(s) = b.get(at..at + 2) {
        w.copy_from_slice(s);
    }
    u16::from_le_bytes(w)
}

fn u32_at(b: &[u8], at: usize) -> u32 {
    let mut w = [0u8; 4];
    if let Some(s) = b.get(at..at + 4) {
        w.copy_from_slice(s);
    }
    u32::from_le_bytes(w)
}

fn f32_at(b: &[u8], at: usize) -> f32 {
    f32::from_bits(u32_at(b, at))
}

impl<'a> Trace<'a> {
    /// Bytes of one step; `None` if they overflow a `usize` (a hostile header's `input_len`
    /// near `u32::MAX` on a 32-bit target).
    pub fn step_len(input_len: usize, num_actions: usize) -> Option<usize> {
        5usize
            .checked_add(input_len)?
            .checked_add(num_actions)?
            .checked_mul(4)?
            .checked_add(2)
    }

    pub fn parse(bytes: &'a [u8]) -> Result<Self, TraceFailure> {
        let header = bytes.get(..HEADER_LEN).ok_or(TraceFailure::Malformed)?;
        if header.get(..4) != Some(MAGIC) || header.get(4) != Some(&VERSION) {
            return Err(TraceFailure::Malformed);
        }
        let kind = match header.get(5) {
            Some(0) => InputKind::Bottleneck,
            Some(1) => InputKind::Observation,
            _ => return Err(TraceFailure::Malformed),
        };
        let steps = u16_at(header, 6);
        let input_len = usize::try_from(u32_at(header, 8)).map_err(|_| TraceFailure::Malformed)?;
        let num_actions = usize::from(u16_at(header, 12));
        let logit_tol = f32_at(header, 16);
        let goal = PolarGoal {
            r: f32_at(header, 20),
            phi: f32_at(header, 24),
        };
        let body = bytes.get(HEADER_LEN..).ok_or(TraceFailure::Malformed)?;
        let expected =
            Self::step_len(input_len, num_actions).and_then(|l| l.checked_mul(usize::from(steps)));
        let finite = logit_tol.is_finite() && goal.r.is_finite() && goal.phi.is_finite();
        if steps == 0 || expected != Some(body.len()) || !finite || logit_tol < 0.0 {
            return Err(TraceFailure::Malformed);
        }
        Ok(Trace {
            kind,
            steps,
            input_len,
            num_actions,
            logit_tol,
            goal,
            body,
        })
    }

    /// Runs every step on `model` in a fresh episode over `hidden` and compares: the same
    /// action each step, every logit within `logit_tol`. `input` holds one step's input.
    pub fn check(
        &self,
        model: &Model<'_>,
        scratch: &mut [f32],
        hidden: &mut [f32],
        input: &mut [f32],
    ) -> Result<(), TraceFailure> {
        let config = model.config();
        let wanted = match self.kind {
            InputKind::Bottleneck => config.bottleneck(),
            InputKind::Observation => config.tokens.saturating_mul(config.embed_dim),
        };
        if self.input_len != wanted || self.num_actions != config.num_actions {
            return Err(TraceFailure::WrongShape);
        }
        let req = model.requirements();
        let input = input
            .get_mut(..self.input_len)
            .ok_or(TraceFailure::BuffersTooSmall)?;
        if scratch.len() < req.scratch_f32 || hidden.len() < req.hidden_f32 {
            return Err(TraceFailure::BuffersTooSmall);
        }
        let mut episode =
            Episode::new(config, hidden).map_err(|_| TraceFailure::BuffersTooSmall)?;
        let refused = |step, e: &policy_core::StepError| TraceFailure::StepRefused {
            step,
            kind: u8::from(crate::wire::StepErrorKind::from(e)),
        };
        episode.start(self.goal).map_err(|e| refused(0, &e))?;
        // `parse` checked that this fits; a trace that did not parse has no steps to run.
        let Some(step_len) = Self::step_len(self.input_len, self.num_actions) else {
            return Err(TraceFailure::Malformed);
        };
        for (step, bytes) in (0..self.steps).zip(self.body.chunks_exact(step_len)) {
            let odom = Odometry {
                x: f32_at(bytes, 0),
                y: f32_at(bytes, 4),
                theta: f32_at(bytes, 8),
                v: f32_at(bytes, 12),
                w: f32_at(bytes, 16),
            };
            let values = bytes.get(20..20 + 4 * self.input_len).unwrap_or(&[]);
            for (v, b) in input.iter_mut().zip(values.chunks_exact(4)) {
                *v = f32_at(b, 0);
            }
            let out = match self.kind {
                InputKind::Bottleneck => model.step_bottleneck(scratch, &mut episode, input, &odom),
                InputKind::Observation => {
                    model.step(scratch, &mut episode, Features::F32(input), &odom)
                }
            }
            .map_err(|e| refused(step, &e))?;
            let tail = 20 + 4 * self.input_len;
            let expected = u16_at(bytes, tail);
            let got = u16::try_from(out.action).unwrap_or(u16::MAX);
            if got != expected {
                return Err(TraceFailure::ActionDiffers {
                    step,
                    got,
                    expected,
                });
            }
            for (index, &l) in (0..).zip(out.logits()) {
                let trainer = f32_at(bytes, tail + 2 + 4 * usize::from(index));
                // A NaN on either side is outside: only a comparable, close value passes.
                let close = (l - trainer).abs() <= self.logit_tol;
                if !close {
                    return Err(TraceFailure::LogitOutside { step, index });
                }
            }
        }
        Ok(())
    }
}

/// The host's side: writes a trace in this format (std only).
#[cfg(feature = "std")]
pub struct TraceWriter {
    bytes: std::vec::Vec<u8>,
    input_len: usize,
    num_actions: usize,
    steps: u16,
}

#[cfg(feature = "std")]
impl TraceWriter {
    pub fn new(
        kind: InputKind,
        input_len: usize,
        num_actions: usize,
        logit_tol: f32,
        goal: PolarGoal,
    ) -> Self {
        let mut bytes = std::vec::Vec::with_capacity(HEADER_LEN);
        bytes.extend_from_slice(MAGIC);
        bytes.push(VERSION);
        bytes.push(kind as u8);
        bytes.extend_from_slice(&0u16.to_le_bytes());
        bytes.extend_from_slice(&(input_len as u32).to_le_bytes());
        bytes.extend_from_slice(&(num_actions as u16).to_le_bytes());
        bytes.extend_from_slice(&0u16.to_le_bytes());
        for v in [logit_tol, goal.r, goal.phi] {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        bytes.extend_from_slice(&0u32.to_le_bytes());
        TraceWriter {
            bytes,
            input_len,
            num_actions,
            steps: 0,
        }
    }

    /// Appends one step: its odometry and input, and the trainer's action and logits
    /// (`WrongShape` if their lengths are not the header's, and nothing appended).
    pub fn step(
        &mut self,
        odom: &Odometry,
        input: &[f32],
        action: u16,
        logits: &[f32],
    ) -> Result<(), TraceFailure> {
        if input.len() != self.input_len || logits.len() != self.num_actions {
            return Err(TraceFailure::WrongShape);
        }
        for v in [odom.x, odom.y, odom.theta, odom.v, odom.w]
            .iter()
            .chain(input)
        {
            self.bytes.extend_from_slice(&v.to_le_bytes());
        }
        self.bytes.extend_from_slice(&action.to_le_bytes());
        for v in logits {
            self.bytes.extend_from_slice(&v.to_le_bytes());
        }
        self.steps = self.steps.saturating_add(1);
        Ok(())
    }

    pub fn finish(mut self) -> std::vec::Vec<u8> {
        if let Some(steps) = self.bytes.get_mut(6..8) {
            steps.copy_from_slice(&self.steps.to_le_bytes());
        }
        self.bytes
    }
}
