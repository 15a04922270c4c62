//! Episode logic: the static goal, odometry relative to the episode's origin, and the paper's
//! reset within `reset_radius` of the goal (weights/README.md, section 3). The hidden state is
//! the caller's buffer; the episode only changes it when a whole step succeeded.

use crate::config::Config;
use crate::error::StepError;
use crate::math::sqrt;

/// Robot odometry relative to the episode start: position (m), heading (rad), linear (m/s)
/// and angular (rad/s) velocity.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Odometry {
    pub x: f32,
    pub y: f32,
    pub theta: f32,
    pub v: f32,
    pub w: f32,
}

impl Odometry {
    pub fn is_finite(&self) -> bool {
        [self.x, self.y, self.theta, self.v, self.w]
            .iter()
            .all(|v| v.is_finite())
    }
}

/// The static point goal, polar, relative to the episode start pose.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PolarGoal {
    pub r: f32,
    pub phi: f32,
}

#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Pose {
    x: f32,
    y: f32,
    theta: f32,
}

/// What the next step feeds the model, decided before anything changes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct StepPlan {
    pub reset: bool,
    pub odom_input: [f32; 5],
    pub goal_input: [f32; 3],
    pub previous_action: Option<usize>,
    origin: Pose,
}

/// One episode's state. `hidden` is layers x H, owned by the caller.
#[derive(Debug)]
pub struct Episode<'h> {
    hidden: &'h mut [f32],
    started: bool,
    goal_point: (f32, f32),
    goal_input: [f32; 3],
    origin: Pose,
    reset_done: bool,
    previous_action: Option<usize>,
    num_actions: usize,
    reset_radius: f32,
}

fn wrap_angle(a: f32) -> f32 {
    libm::atan2f(libm::sinf(a), libm::cosf(a))
}

impl<'h> Episode<'h> {
    /// An episode for `config` over the caller's hidden-state buffer (layers x H values).
    pub fn new(config: &Config, hidden: &'h mut [f32]) -> Result<Self, StepError> {
        let needed = config.num_layers * config.hidden_size;
        if hidden.len() < needed {
            return Err(StepError::BufferTooSmall {
                buffer: "hidden",
                needed,
                got: hidden.len(),
            });
        }
        Ok(Episode {
            hidden: &mut hidden[..needed],
            started: false,
            goal_point: (0.0, 0.0),
            goal_input: [0.0, 1.0, 0.0],
            origin: Pose::default(),
            reset_done: false,
            previous_action: None,
            num_actions: config.num_actions,
            reset_radius: config.reset_radius,
        })
    }

    /// Starts an episode towards `goal`: hidden state zero, no previous action.
    pub fn start(&mut self, goal: PolarGoal) -> Result<(), StepError> {
        if !(goal.r.is_finite() && goal.phi.is_finite()) {
            return Err(StepError::NonFiniteInput { input: "goal" });
        }
        let (s, c) = (libm::sinf(goal.phi), libm::cosf(goal.phi));
        self.hidden.fill(0.0);
        self.started = true;
        self.goal_point = (goal.r * c, goal.r * s);
        self.goal_input = [goal.r, c, s];
        self.origin = Pose::default();
        // Already within the radius at the start: the goal was just given relative to here.
        self.reset_done = goal.r < self.reset_radius;
        self.previous_action = None;
        Ok(())
    }

    pub fn hidden(&self) -> &[f32] {
        self.hidden
    }

    pub fn is_started(&self) -> bool {
        self.started
    }

    /// Whether the reset near the goal has happened in this episode.
    pub fn reset_done(&self) -> bool {
        self.reset_done
    }

    /// The action fed as "previous" on the next step; `None` at the start of an episode and
    /// right after the reset near the goal (the embedding's extra row, index `num_actions`).
    pub fn previous_action(&self) -> Option<usize> {
        self.previous_action
    }

    /// Overrides the previous action for the next step, as a replay does (teacher forcing).
    pub fn set_previous_action(&mut self, action: Option<usize>) -> Result<(), StepError> {
        if let Some(index) = action.filter(|&a| a >= self.num_actions) {
            return Err(StepError::BadAction {
                index,
                num_actions: self.num_actions,
            });
        }
        self.previous_action = action;
        Ok(())
    }

    /// Decides the reset and the encoder inputs for a step at `odom`, changing nothing.
    pub(crate) fn plan(&self, odom: &Odometry) -> Result<StepPlan, StepError> {
        if !self.started {
            return Err(StepError::EpisodeNotStarted);
        }
        if !odom.is_finite() {
            return Err(StepError::NonFiniteInput { input: "odometry" });
        }
        let (gx, gy) = self.goal_point;
        let (dx, dy) = (gx - odom.x, gy - odom.y);
        let reset = !self.reset_done && sqrt(dx * dx + dy * dy) < self.reset_radius;
        let (origin, goal_input, previous_action) = if reset {
            let here = Pose {
                x: odom.x,
                y: odom.y,
                theta: odom.theta,
            };
            let (s, c) = (libm::sinf(here.theta), libm::cosf(here.theta));
            let (rx, ry) = (c * dx + s * dy, -s * dx + c * dy);
            let rho = sqrt(rx * rx + ry * ry);
            let goal = if rho > 0.0 {
                [rho, rx / rho, ry / rho]
            } else {
                [0.0, 1.0, 0.0]
            };
            (here, goal, None)
        } else {
            (self.origin, self.goal_input, self.previous_action)
        };
        let (s, c) = (libm::sinf(origin.theta), libm::cosf(origin.theta));
        let (ox, oy) = (odom.x - origin.x, odom.y - origin.y);
        let odom_input = [
            c * ox + s * oy,
            -s * ox + c * oy,
            wrap_angle(odom.theta - origin.theta),
            odom.v,
            odom.w,
        ];
        Ok(StepPlan {
            reset,
            odom_input,
            goal_input,
            previous_action,
            origin,
        })
    }

    /// Whether the next step must start from a zero hidden state.
    pub(crate) fn hidden_for(&self, plan: &StepPlan) -> Option<&[f32]> {
        (!plan.reset).then_some(&*self.hidden)
    }

    /// Applies a successful step: the new hidden state and the action chosen.
    pub(crate) fn commit(&mut self, plan: &StepPlan, new_hidden: &[f32], action: usize) {
        self.hidden
            .copy_from_slice(&new_hidden[..self.hidden.len()]);
        if plan.reset {
            self.reset_done = true;
            self.origin = plan.origin;
            self.goal_input = plan.goal_input;
        }
        self.previous_action = Some(action);
    }
}
