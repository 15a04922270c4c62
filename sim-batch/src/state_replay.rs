//! policy-core stepped on recorded states, the controller's way (a lidar blob's scan as f32
//! metres, the episode's goal and reset rule in `policy_core::Episode`), with the previous
//! action teacher-forced as `policy-tools verify` does, so one differing action does not
//! change the states the rest of the comparison runs on.

use std::fmt;

use policy_core::{Episode, Features, Model, Odometry, PolarGoal, StepError};

/// T recorded steps, row-major.
pub struct Steps<'a> {
    /// T x beams link ranges (m).
    pub ranges: &'a [f32],
    /// T x 5: x, y, theta, v, w relative to the episode start.
    pub odometry: &'a [f32],
    /// T x 2: the episode's polar goal (r, phi).
    pub goal: &'a [f32],
    pub episode_start: &'a [bool],
    /// The previous action fed at each step; `num_actions` for none.
    pub prev_action: &'a [usize],
}

#[derive(Debug)]
pub enum ReplayError {
    /// The first step does not start an episode.
    NoStart,
    Step {
        step: usize,
        error: StepError,
    },
}

impl fmt::Display for ReplayError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ReplayError::NoStart => write!(f, "step 0 does not start an episode"),
            ReplayError::Step { step, error } => write!(f, "step {step}: {error:?}"),
        }
    }
}

pub fn replay(model: &Model<'_>, s: &Steps<'_>) -> Result<Vec<usize>, ReplayError> {
    let c = model.config();
    let beams = c.tokens;
    let req = model.requirements();
    let mut scratch = vec![0f32; req.scratch_f32];
    let mut hidden = vec![0f32; req.hidden_f32];
    let mut ep =
        Episode::new(c, &mut hidden).map_err(|error| ReplayError::Step { step: 0, error })?;
    let mut out = Vec::with_capacity(s.episode_start.len());
    for (t, &start) in s.episode_start.iter().enumerate() {
        let err = |error| ReplayError::Step { step: t, error };
        if start {
            let g = &s.goal[2 * t..2 * t + 2];
            ep.start(PolarGoal { r: g[0], phi: g[1] }).map_err(err)?;
        } else if t == 0 {
            return Err(ReplayError::NoStart);
        } else {
            let p = s.prev_action[t];
            ep.set_previous_action((p < c.num_actions).then_some(p))
                .map_err(err)?;
        }
        let o = &s.odometry[5 * t..5 * t + 5];
        let odom = Odometry {
            x: o[0],
            y: o[1],
            theta: o[2],
            v: o[3],
            w: o[4],
        };
        let ranges = &s.ranges[beams * t..beams * (t + 1)];
        let step = model
            .step(&mut scratch, &mut ep, Features::F32(ranges), &odom)
            .map_err(err)?;
        out.push(step.action);
    }
    Ok(out)
}
