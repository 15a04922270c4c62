//! The firmware's rounds on the host (`policy-tools drive --sim --rounds`): firmware-bridge's
//! `Controller` run as firmware/src/session.rs runs it, one round a millisecond, fed through
//! the lockstep link's serial-line model (lockstep.rs `Line`, 921600 baud, bytes queued at a
//! round arriving from the next one on), with the policy step begun in the round a decision is
//! due and handed back [`HAND_BACK_ROUNDS`] rounds later, as the M7 hands it back. The PIL
//! schedule (pil.rs) drives it exactly as it drives the firmware under QEMU, so the two give
//! the same episodes where the host's policy step agrees with the target's; what the
//! in-process 30 Hz path (`sim::deployed`) cannot give: its controller is polled once a tick,
//! decides in the poll its tick's sensors arrive in, and its limiter ramps a whole tick at
//! once, the new target's included, where the firmware ramps a millisecond at a time from
//! the round its step is handed back (pil.rs has the figures).

use firmware_bridge::host::LinkHost;
use firmware_bridge::wire::{Command, Status};
use firmware_bridge::{Controller, Instant, Poll, StepJob, SupervisorConfig, Workspace};
use policy_core::{Model, StepOutput};

use crate::lockstep::Line;
use crate::pil::Target;
use crate::run_error::RunError;

/// Rounds from the one a step begins in to the one it is handed back at, on the M7
/// (mps2-an500) under `-icount shift=0`: the lidar agent's step takes 1.92-1.94 ms of thread
/// mode (the poll log's `S` records), done inside the second round after it began.
pub const HAND_BACK_ROUNDS: u32 = 2;

/// The firmware's status period (firmware/src/session.rs), counted as its uplinks are.
pub(crate) const STATUS_EVERY_MS: u32 = 100;

/// The controller, its step job and the line into it, at round `ms`.
pub(crate) struct Emulated<'a, 'm, 'w> {
    model: &'m Model<'w>,
    ctl: Controller<'m, 'w, 'a>,
    job: StepJob<'a>,
    /// The round the job out began at (none: the job is spare).
    out_since: Option<u32>,
    scratch: &'a mut [f32],
    step_scratch: &'a mut [f32],
    line: Line,
    /// Bytes arrived and not yet consumed.
    pending: Vec<u8>,
    /// The round the host acts at (not yet run).
    ms: u32,
    host: LinkHost,
    commands: Vec<Command>,
    statuses: Vec<Status>,
    faults: u64,
    /// The supervised output at the end of each round since the host's last look.
    outputs: Vec<(u32, f32, f32, u16)>,
}

/// The buffers an [`Emulated`] controller borrows: the rounds' scratch and hidden state, and
/// the step's own scratch, hidden state and input.
pub(crate) struct Buffers {
    scratch: Vec<f32>,
    step_scratch: Vec<f32>,
    hidden: Vec<f32>,
    step_hidden: Vec<f32>,
    input: Vec<f32>,
}

impl Buffers {
    pub(crate) fn for_model(model: &Model<'_>) -> Self {
        let req = model.requirements();
        Buffers {
            scratch: vec![0f32; req.scratch_f32],
            step_scratch: vec![0f32; req.scratch_f32],
            hidden: vec![0f32; req.hidden_f32],
            step_hidden: vec![0f32; req.hidden_f32],
            input: vec![0f32; StepJob::input_f32(model)],
        }
    }
}

impl<'a, 'm, 'w> Emulated<'a, 'm, 'w> {
    /// A controller for `model` deciding with `supervisor`, at round 1 (the firmware's first).
    pub(crate) fn new(
        model: &'m Model<'w>,
        supervisor: SupervisorConfig,
        b: &'a mut Buffers,
    ) -> Result<Self, RunError> {
        Ok(Emulated {
            model,
            ctl: Controller::new(model, &mut b.hidden, supervisor)?,
            job: StepJob::new(model, &mut b.step_hidden, &mut b.input)?,
            out_since: None,
            scratch: &mut b.scratch,
            step_scratch: &mut b.step_scratch,
            line: Line::default(),
            pending: Vec::new(),
            ms: 1,
            host: LinkHost::new(),
            commands: Vec::new(),
            statuses: Vec::new(),
            faults: 0,
            outputs: Vec::new(),
        })
    }

    /// The round at `self.ms`, as firmware/src/session.rs `Rounds::round` runs it: the bytes
    /// arrived by now, the step handed back first, then polls until one makes no progress.
    fn round(&mut self) {
        let ms = self.ms;
        let now = Instant::from_millis(u64::from(ms));
        let (_, bytes) = self.line.answer(ms, 1, u32::MAX);
        self.pending.extend(bytes);
        let mut stepped: Option<StepOutput> = None;
        if self
            .out_since
            .is_some_and(|began| ms >= began + HAND_BACK_ROUNDS)
        {
            self.job.run(self.model, self.step_scratch);
            stepped = self.ctl.finish(&mut self.job, now);
            self.out_since = None;
        }
        let mut ws = Workspace::new(&mut *self.scratch);
        loop {
            let p: Poll = self.ctl.poll(&mut ws, &self.pending, now);
            self.pending.drain(..p.consumed);
            if stepped.take().is_some() {
                self.commands.push(p.command);
            }
            self.faults += u64::from(p.fault.is_some());
            let mut began = false;
            if let (Some(d), None) = (p.due, self.out_since) {
                if self.ctl.begin(&mut ws, &d, &mut self.job, now) {
                    self.out_since = Some(ms);
                    began = true;
                }
            }
            let spent = ws.is_spent();
            if spent {
                // A lidar agent's scans never stream into the workspace; re-lent as the
                // firmware re-lends it, for any other observation.
                ws = Workspace::new(&mut *self.scratch);
            }
            if p.consumed > 0 || began || spent {
                continue;
            }
            self.outputs
                .push((ms, p.command.v, p.command.w, p.faults.0));
            if ms.is_multiple_of(STATUS_EVERY_MS) {
                self.statuses.push(self.ctl.status());
            }
            break;
        }
        self.ms += 1;
    }

    /// Runs rounds until the host's hello has opened the link (its packets counted).
    pub(crate) fn open(&mut self, hello: &[u8]) -> Result<(), RunError> {
        self.send(hello)?;
        while self.ctl.counters().packets_ok == 0 {
            self.round();
        }
        Ok(())
    }
}

impl Target for Emulated<'_, '_, '_> {
    fn ms(&self) -> u32 {
        self.ms
    }

    fn host(&mut self) -> &mut LinkHost {
        &mut self.host
    }

    fn send(&mut self, bytes: &[u8]) -> Result<(), RunError> {
        self.line.send(bytes);
        Ok(())
    }

    fn advance_to(&mut self, ms: u32) -> Result<(), RunError> {
        while self.ms < ms {
            self.round();
        }
        Ok(())
    }

    fn commands(&self) -> &[Command] {
        &self.commands
    }

    fn output_at(&mut self, ms: u32) -> Result<(f32, f32, u16), RunError> {
        let at = self.outputs.iter().rev().find(|o| o.0 <= ms);
        let out = at.map_or((0.0, 0.0, 0), |&(_, v, w, f)| (v, w, f));
        self.outputs.retain(|o| o.0 >= ms);
        Ok(out)
    }

    fn statuses(&self) -> &[Status] {
        &self.statuses
    }

    fn counts(&self) -> (u64, u64, u64, u64) {
        (
            self.commands.len() as u64,
            self.statuses.len() as u64,
            self.faults,
            0,
        )
    }
}
