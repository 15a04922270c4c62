//! A policy step taken out of the controller, so that it can run below the supervisor
//! (issue 25): [`Controller::begin`] copies what the step needs into a [`StepJob`] (the
//! observation as values, the episode's state into the job's own hidden buffer, the decision's
//! odometry), [`StepJob::run`] steps it with no access to the controller, and
//! [`Controller::finish`] hands the result back, applying it only if it still applies.
//!
//! The rules (firmware-bridge/README.md, "A step below the supervisor"):
//! - The decision is **taken** at `begin`: its observation and odometry are fixed then, the
//!   decision clock moves on, and the observation counts as stepped on (nothing older or equal
//!   is held again). The controller keeps polling, intaking and supervising while the job
//!   runs: newer observations are held for the next decision, which waits in its window while
//!   the job is out (one job at a time) and is missed if the job outlives the window.
//! - The result **applies** at `finish` only if the session, the episode (its id and its
//!   start: a restart under the same id counts) and the running mode are those `begin` saw,
//!   and the result is at most one decision period old (counted from `begin`): a target
//!   older than a period never drives. Otherwise it is dropped as `Outdated`; a refused step
//!   is reported as a frame refusal, as [`Controller::decide`] does.
//! - An applied result drives from the next poll: the frame watchdog is fed at `finish`, the
//!   hidden state taken from the job. Until then the supervisor drives the previous target,
//!   with every watchdog and zone live.
//!
//! A streamed feature frame is finished (its projection completed) at `begin` and its
//! bottleneck copied, so the workspace is free again at once; the job then steps from the
//! bottleneck, which gives the same bits as stepping the frame (policy-core's
//! `step_bottleneck` copies the values where `Frame::finish` leaves them).

use policy_core::{Episode, Model, StepError, StepOutput};

use super::{step_values, Controller, Decision, Kind, Workspace, MAX_INPUT_VALUES};
use crate::reassembly::DropReason;
use crate::time::Instant;
use crate::wire::Mode;

/// Which episode a job was for: a result applies only to the same one.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub(super) struct JobTag {
    session: Option<u32>,
    episode: Option<u32>,
    starts: u32,
}

/// One step's inputs, out of the controller, and then its result.
pub struct StepJob<'j> {
    episode: Episode<'j>,
    input: &'j mut [f32],
    values: usize,
    /// What the input is: a scan (stepped through the blob's projector), else a bottleneck
    /// (a streamed frame's is projected at `begin`).
    kind: Kind,
    decision: Option<Decision>,
    tag: JobTag,
    began: Instant,
    result: Option<Result<StepOutput, StepError>>,
}

impl<'j> StepJob<'j> {
    /// f32 values of the input buffer a job needs for `model`: its bottleneck (a streamed
    /// frame's, copied at `begin`) or the largest whole observation.
    pub fn input_f32(model: &Model<'_>) -> usize {
        model.config().bottleneck().max(MAX_INPUT_VALUES)
    }

    /// An empty job over its own hidden state (`requirements().hidden_f32`) and input buffer
    /// ([`Self::input_f32`]).
    pub fn new(
        model: &Model<'_>,
        hidden: &'j mut [f32],
        input: &'j mut [f32],
    ) -> Result<Self, StepError> {
        let needed = Self::input_f32(model);
        if input.len() < needed {
            return Err(StepError::BufferTooSmall {
                buffer: "step job input",
                needed,
                got: input.len(),
            });
        }
        Ok(StepJob {
            episode: Episode::new(model.config(), hidden)?,
            input,
            values: 0,
            kind: Kind::Bottleneck,
            decision: None,
            tag: JobTag::default(),
            began: Instant::from_micros(0),
            result: None,
        })
    }

    /// The decision this job holds, from `begin` to `finish`.
    pub fn decision(&self) -> Option<&Decision> {
        self.decision.as_ref()
    }

    /// Whether it holds a decision not yet stepped.
    pub fn is_pending(&self) -> bool {
        self.decision.is_some() && self.result.is_none()
    }

    /// Runs the step in `scratch` (`requirements().scratch_f32`), touching nothing but the
    /// job and the scratch: this is what runs below the supervisor. Does nothing unless
    /// [`Self::is_pending`].
    pub fn run(&mut self, model: &Model<'_>, scratch: &mut [f32]) {
        let Some(d) = self.decision.filter(|_| self.result.is_none()) else {
            return;
        };
        let values = self.input.get(..self.values).unwrap_or(&[]);
        let out = step_values(
            model,
            scratch,
            &mut self.episode,
            values,
            self.kind,
            &d.odometry,
        );
        self.result = Some(out);
    }
}

impl<'m, 'w> Controller<'m, 'w, '_> {
    fn job_tag(&self) -> JobTag {
        JobTag {
            session: self.core.session,
            episode: self.core.episode_id,
            starts: self.core.starts,
        }
    }

    /// Takes decision `d` (from [`super::Poll::due`]) into `job`: its observation, the
    /// episode's state and the odometry. `false` if `job` already holds one, the observation
    /// is no longer held, or a streamed frame is not complete in `ws`; a frame whose
    /// projection policy-core refuses is dropped and reported (`false`, the workspace spent).
    /// A streamed frame leaves `ws` spent (lend the scratch again).
    pub fn begin<'s>(
        &mut self,
        ws: &mut Workspace<'s, 'w>,
        d: &Decision,
        job: &mut StepJob<'_>,
        now: Instant,
    ) -> bool
    where
        'm: 's,
    {
        if job.decision.is_some() {
            return false;
        }
        let Some(held) = self.core.held.filter(|h| h.held.id == d.observation) else {
            return false;
        };
        let core = &mut self.core;
        let values = match held.kind {
            Kind::Features => {
                let Workspace::Complete(_) = ws else {
                    return false;
                };
                let Workspace::Complete(frame) = core::mem::replace(ws, Workspace::Spent) else {
                    return false;
                };
                let projected = match frame.finish() {
                    Ok(p) => p,
                    Err(e) => {
                        core.held = None;
                        core.refuse_frame(d.observation, e);
                        return false;
                    }
                };
                let b = projected.bottleneck();
                let Some(dst) = job.input.get_mut(..b.len()) else {
                    return false;
                };
                dst.copy_from_slice(b);
                b.len()
            }
            Kind::Bottleneck | Kind::Scan => {
                let src = core.bottleneck.get(..held.values).unwrap_or(&[]);
                let Some(dst) = job.input.get_mut(..src.len()) else {
                    return false;
                };
                dst.copy_from_slice(src);
                src.len()
            }
        };
        if job.episode.copy_from(&core.episode).is_err() {
            return false;
        }
        job.values = values;
        job.kind = held.kind;
        core.held = None;
        core.last_stepped = Some(d.observation);
        core.clock.taken();
        job.decision = Some(*d);
        job.began = now;
        job.result = None;
        job.tag = self.job_tag();
        true
    }

    /// Hands `job`'s result back at `now` and empties the job. The step's output if it
    /// applied (it drives from the next poll), `None` if it was refused, superseded (another
    /// session or episode, the episode over) or older than a decision period, each counted
    /// and reported as a dropped frame, or if the job held nothing.
    pub fn finish(&mut self, job: &mut StepJob<'_>, now: Instant) -> Option<StepOutput> {
        let d = job.decision.take()?;
        let result = job.result.take();
        let period = self.core.clock.config().period;
        let current = job.tag == self.job_tag()
            && self.core.mode == Mode::Running
            && now.since(job.began).micros() <= period.micros();
        let core = &mut self.core;
        match result {
            Some(Ok(out)) if current => {
                if core.episode.copy_from(&job.episode).is_err() {
                    core.drop_frame(d.observation, DropReason::Outdated);
                    return None;
                }
                core.on_step(&d, out, now);
                Some(out)
            }
            Some(Err(e)) => {
                core.refuse_frame(d.observation, e);
                None
            }
            // Never run, or no longer current.
            _ => {
                core.drop_frame(d.observation, DropReason::Outdated);
                None
            }
        }
    }
}
