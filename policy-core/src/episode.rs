//! Episode logic: the static goal, odometry relative to the episode's origin, and the paper's
//! reset within `reset_radius` of the goal (weights/README.md, section 3). The hidden state is
//! the caller's buffer; the episode only changes it when a whole step succeeded.
//!
//! Odometry comes either relative to the episode start ([`Episode::start`], what the trainer
//! sees) or absolute, in whatever frame the robot's odometry keeps ([`Episode::start_at`]):
//! then the episode expresses every pose in the start pose's frame itself, and the rules of
//! section 3 apply to that unchanged.

use crate::config::Config;
use crate::error::StepError;
use crate::math::sqrt;

/// Robot odometry: position (m), heading (rad), linear (m/s) and angular (rad/s) velocity;
/// relative to the episode start, or absolute after [`Episode::start_at`].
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

/// A planar pose: position (m) and heading (rad).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Pose {
    pub x: f32,
    pub y: f32,
    pub theta: f32,
}

impl Pose {
    pub fn is_finite(&self) -> bool {
        [self.x, self.y, self.theta].iter().all(|v| v.is_finite())
    }

    /// `odom` expressed in this pose's frame (weights/README.md section 3, absolute
    /// odometry). The heading is not wrapped here: the encoder's input wraps it once.
    fn relative(&self, odom: &Odometry) -> Odometry {
        let (s, c) = (libm::sinf(self.theta), libm::cosf(self.theta));
        let (dx, dy) = (odom.x - self.x, odom.y - self.y);
        Odometry {
            x: c * dx + s * dy,
            y: -s * dx + c * dy,
            theta: odom.theta - self.theta,
            v: odom.v,
            w: odom.w,
        }
    }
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
    state: State,
    /// Counts starts and committed steps (wrapping): which hidden state products were for.
    generation: u32,
}

/// Everything of an episode but its hidden buffer, as one value: [`Episode::copy_from`]
/// copies it whole, so a field added here can never be left out of a copy.
#[derive(Clone, Copy, Debug)]
struct State {
    started: bool,
    goal_point: (f32, f32),
    goal_input: [f32; 3],
    origin: Pose,
    /// The start pose in the odometry's frame, when odometry is absolute.
    anchor: Option<Pose>,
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
            state: State {
                started: false,
                goal_point: (0.0, 0.0),
                goal_input: [0.0, 1.0, 0.0],
                origin: Pose::default(),
                anchor: None,
                reset_done: false,
                previous_action: None,
                num_actions: config.num_actions,
                reset_radius: config.reset_radius,
            },
            generation: 0,
        })
    }

    /// Starts an episode towards `goal`: hidden state zero, no previous action. The
    /// odometry of its steps is relative to the start pose (reads zero at the start).
    pub fn start(&mut self, goal: PolarGoal) -> Result<(), StepError> {
        self.start_anchored(goal, None)
    }

    /// Starts an episode towards `goal`, given relative to `start`, a pose in the robot's
    /// odometry frame: the odometry of its steps is absolute in that frame, and the episode
    /// re-anchors it at `start` itself. Started at the zero pose, it steps exactly as
    /// [`Episode::start`] does.
    pub fn start_at(&mut self, goal: PolarGoal, start: Pose) -> Result<(), StepError> {
        if !start.is_finite() {
            return Err(StepError::NonFiniteInput {
                input: "start pose",
            });
        }
        self.start_anchored(goal, Some(start))
    }

    fn start_anchored(&mut self, goal: PolarGoal, anchor: Option<Pose>) -> Result<(), StepError> {
        if !(goal.r.is_finite() && goal.phi.is_finite()) {
            return Err(StepError::NonFiniteInput { input: "goal" });
        }
        self.state.anchor = anchor;
        self.generation = self.generation.wrapping_add(1);
        let (s, c) = (libm::sinf(goal.phi), libm::cosf(goal.phi));
        self.hidden.fill(0.0);
        self.state.started = true;
        self.state.goal_point = (goal.r * c, goal.r * s);
        self.state.goal_input = [goal.r, c, s];
        self.state.origin = Pose::default();
        // Already within the radius at the start: the goal was just given relative to here.
        // The same f32 distance as the reset rule, from the start pose (the origin): `goal.r`
        // itself can sit an ulp on the other side of the radius from the goal point's norm.
        self.state.reset_done = self.within_radius(0.0, 0.0);
        self.state.previous_action = None;
        Ok(())
    }

    pub fn hidden(&self) -> &[f32] {
        self.hidden
    }

    pub fn is_started(&self) -> bool {
        self.state.started
    }

    /// Whether the reset near the goal has happened in this episode.
    pub fn reset_done(&self) -> bool {
        self.state.reset_done
    }

    /// The action fed as "previous" on the next step; `None` at the start of an episode and
    /// right after the reset near the goal (the embedding's extra row, index `num_actions`).
    pub fn previous_action(&self) -> Option<usize> {
        self.state.previous_action
    }

    /// Overrides the previous action for the next step, as a replay does (teacher forcing).
    pub fn set_previous_action(&mut self, action: Option<usize>) -> Result<(), StepError> {
        if let Some(index) = action.filter(|&a| a >= self.state.num_actions) {
            return Err(StepError::BadAction {
                index,
                num_actions: self.state.num_actions,
            });
        }
        self.state.previous_action = action;
        Ok(())
    }

    /// Makes this episode a copy of `other` (hidden state, goal, reset, previous action),
    /// over this episode's own hidden buffer: a step can then run on the copy while the
    /// original stays as it was, and the copy be taken back only if the step still applies
    /// (firmware-bridge's `StepJob`, a step preemptible below the supervisor, issue 25).
    /// Refused, changing nothing, when the two are for different layer or action counts.
    pub fn copy_from(&mut self, other: &Episode<'_>) -> Result<(), StepError> {
        if self.hidden.len() != other.hidden.len()
            || self.state.num_actions != other.state.num_actions
        {
            return Err(StepError::BufferTooSmall {
                buffer: "hidden",
                needed: other.hidden.len(),
                got: self.hidden.len(),
            });
        }
        self.hidden.copy_from_slice(other.hidden);
        self.state = other.state;
        // A new content for this buffer: products cached for its old identity must not match.
        self.generation = self.generation.wrapping_add(1);
        Ok(())
    }

    /// Whether the f32 distance from `(x, y)` (start frame) to the goal point is below the
    /// reset radius: the one definition both the start and the reset rule use.
    fn within_radius(&self, x: f32, y: f32) -> bool {
        let (gx, gy) = self.state.goal_point;
        let (dx, dy) = (gx - x, gy - y);
        sqrt(dx * dx + dy * dy) < self.state.reset_radius
    }

    /// Decides the reset and the encoder inputs for a step at `odom`, changing nothing.
    pub(crate) fn plan(&self, odom: &Odometry) -> Result<StepPlan, StepError> {
        if !self.state.started {
            return Err(StepError::EpisodeNotStarted);
        }
        if !odom.is_finite() {
            return Err(StepError::NonFiniteInput { input: "odometry" });
        }
        let relative = self.state.anchor.map(|a| a.relative(odom));
        if !relative.as_ref().is_none_or(Odometry::is_finite) {
            // Finite poses far apart enough to overflow their difference.
            return Err(StepError::NonFiniteInput {
                input: "odometry relative to the start pose",
            });
        }
        let odom = relative.as_ref().unwrap_or(odom);
        let (gx, gy) = self.state.goal_point;
        let (dx, dy) = (gx - odom.x, gy - odom.y);
        let reset = !self.state.reset_done && self.within_radius(odom.x, odom.y);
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
            (
                self.state.origin,
                self.state.goal_input,
                self.state.previous_action,
            )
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
            self.state.reset_done = true;
            self.state.origin = plan.origin;
            self.state.goal_input = plan.goal_input;
        }
        self.state.previous_action = Some(action);
        self.generation = self.generation.wrapping_add(1);
    }

    /// Which hidden state this is: the buffer's address and the generation. Products of the
    /// hidden state computed elsewhere (`two_core`) are used only for the same identity.
    pub(crate) fn identity(&self) -> (usize, u32) {
        (self.hidden.as_ptr() as usize, self.generation)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Config, Projector};

    /// Not the paper's 2.0: at a power of two the goal point's norm cannot round to the ulp
    /// above (it is twice the ulp below), and every boundary case is wanted here.
    const RADIUS: f32 = 3.0;

    fn config() -> Config {
        config_with(RADIUS)
    }

    fn config_with(reset_radius: f32) -> Config {
        Config {
            reset_radius,
            ..Config::paper(Projector::Pca { components: 4 })
        }
    }

    /// The f32 norm of the goal point `(r cos phi, r sin phi)`, as the contract computes it.
    fn goal_norm(r: f32, phi: f32) -> f32 {
        let (gx, gy) = (r * libm::cosf(phi), r * libm::sinf(phi));
        sqrt(gx * gx + gy * gy)
    }

    /// The first `phi = k / 1000` whose goal point at `r` has exactly the norm `norm`.
    fn phi_with_norm(r: f32, norm: f32) -> f32 {
        (1..100_000)
            .map(|k| k as f32 / 1000.0)
            .find(|&phi| goal_norm(r, phi) == norm)
            .expect("some heading rounds the goal point's norm to `norm`")
    }

    #[test]
    fn a_copy_steps_like_the_original() {
        let c = config();
        let n = c.num_layers * c.hidden_size;
        let (mut ha, mut hb) = ([0.5f32; 4096], [0.0f32; 4096]);
        assert!(n <= ha.len());
        let mut a = Episode::new(&c, &mut ha[..n]).unwrap();
        a.start_at(
            PolarGoal { r: 5.0, phi: 0.3 },
            Pose {
                x: 1.0,
                y: -2.0,
                theta: 0.2,
            },
        )
        .unwrap();
        a.set_previous_action(Some(1)).unwrap();
        let mut b = Episode::new(&c, &mut hb[..n]).unwrap();
        assert_ne!(b.plan(&AT_START).ok(), a.plan(&AT_START).ok());
        b.copy_from(&a).unwrap();
        assert_eq!(b.plan(&AT_START).unwrap(), a.plan(&AT_START).unwrap());
        assert_eq!(b.hidden(), a.hidden());
        assert_eq!(b.previous_action(), Some(1));
        let other = config_with(2.0);
        let mut short = [0.0f32; 1];
        let mut s = Episode::new(
            &Config {
                num_layers: 1,
                hidden_size: 1,
                ..other
            },
            &mut short,
        )
        .unwrap();
        assert!(s.copy_from(&a).is_err());
        assert!(!s.is_started());
    }

    const AT_START: Odometry = Odometry {
        x: 0.0,
        y: 0.0,
        theta: 0.0,
        v: 0.0,
        w: 0.0,
    };

    /// `reset_done` after the start, and whether a step still at the start pose resets.
    fn start_then_first_step(goal: PolarGoal) -> (bool, bool) {
        start_then_first_step_with(RADIUS, goal)
    }

    fn start_then_first_step_with(radius: f32, goal: PolarGoal) -> (bool, bool) {
        let c = config_with(radius);
        let mut hidden = [0f32; 2 * 1024];
        let mut episode = Episode::new(&c, &mut hidden).unwrap();
        episode.start(goal).unwrap();
        let first = episode.plan(&AT_START).unwrap();
        (episode.reset_done(), first.reset)
    }

    /// Whether a step at `odom` resets, in an episode just started towards `goal`.
    fn resets_at(goal: PolarGoal, odom: Odometry) -> bool {
        let c = config();
        let mut hidden = [0f32; 2 * 1024];
        let mut episode = Episode::new(&c, &mut hidden).unwrap();
        episode.start(goal).unwrap();
        episode.plan(&odom).unwrap().reset
    }

    /// Halfway to the goal point: well within the radius.
    fn halfway(goal: PolarGoal) -> Odometry {
        Odometry {
            x: 0.5 * goal.r * libm::cosf(goal.phi),
            y: 0.5 * goal.r * libm::sinf(goal.phi),
            ..AT_START
        }
    }

    const ULP_BELOW: f32 = f32::from_bits(RADIUS.to_bits() - 1);
    const ULP_ABOVE: f32 = f32::from_bits(RADIUS.to_bits() + 1);

    #[test]
    fn goal_point_exactly_on_the_radius_is_outside() {
        // `r` one ulp inside the radius, but the goal point's f32 norm exactly on it: the start
        // is outside (`r < radius` said inside), so the reset fires when the robot gets close.
        let phi = phi_with_norm(ULP_BELOW, RADIUS);
        let goal = PolarGoal { r: ULP_BELOW, phi };
        assert_eq!(start_then_first_step(goal), (false, false), "phi {phi}");
        assert!(resets_at(goal, halfway(goal)), "phi {phi}");
        // And with `r` on the radius too (phi = 0: the goal point is exactly (3, 0)).
        let goal = PolarGoal {
            r: RADIUS,
            phi: 0.0,
        };
        assert_eq!(goal_norm(RADIUS, 0.0), RADIUS);
        assert_eq!(start_then_first_step(goal), (false, false));
        assert!(resets_at(goal, halfway(goal)));
    }

    #[test]
    fn goal_one_ulp_inside_counts_as_reset_at_the_start() {
        // `r` exactly the radius, but the goal point's f32 norm one ulp below it: the start
        // counts as already reset (`r < radius` said outside), so neither the first step at
        // the start nor any later one resets.
        let phi = phi_with_norm(RADIUS, ULP_BELOW);
        let goal = PolarGoal { r: RADIUS, phi };
        assert_eq!(start_then_first_step(goal), (true, false), "phi {phi}");
        assert!(!resets_at(goal, halfway(goal)), "phi {phi}");
        // The same at the paper's radius.
        let paper = 2.0;
        let phi = phi_with_norm(paper, f32::from_bits(paper.to_bits() - 1));
        let goal = PolarGoal { r: paper, phi };
        assert_eq!(start_then_first_step_with(paper, goal), (true, false));
    }

    #[test]
    fn goal_one_ulp_outside_is_reset_on_arrival() {
        for r in [RADIUS, ULP_ABOVE] {
            let phi = phi_with_norm(r, ULP_ABOVE);
            let goal = PolarGoal { r, phi };
            assert_eq!(
                start_then_first_step(goal),
                (false, false),
                "r {r} phi {phi}"
            );
            assert!(resets_at(goal, halfway(goal)), "r {r} phi {phi}");
        }
    }

    #[test]
    fn no_goal_resets_on_the_first_step_at_the_start_pose() {
        // Whatever `r` and `phi`, the start and the reset rule agree: a step at the start pose
        // never resets (the goal was just given relative to here).
        for k in 0..4000 {
            let r = f32::from_bits(RADIUS.to_bits() - 20 + (k % 40));
            let phi = (k as f32) * 0.0157 - 31.4;
            let (_, reset) = start_then_first_step(PolarGoal { r, phi });
            assert!(!reset, "r {r:e} phi {phi}");
        }
    }
}
