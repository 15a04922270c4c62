//! A model update to the firmware under QEMU (issue 26; wire schema 8): the firmware boots
//! with the old model, the host opens a session for it, streams the signed bundle with
//! `firmware_bridge::host::UpdateSender` between keepalives and reports each stage the
//! controller sends. On a confirmation the firmware has swapped to a fresh controller over the
//! new model: the host then opens a session for the new model's id, which the controller
//! accepts, and checks that a Hello for the old one is refused; on a refusal, the old model's
//! session is still open and a goal still starts its episode.

use std::time::{Duration, Instant};

use firmware_bridge::host::{UpdateOutcome, UpdateSender};
use firmware_bridge::wire::{FaultCode, Mode, UpdateReport, Uplink};
use firmware_bridge::ModelId;

use crate::error::HilError;
use crate::qemu::QemuConfig;
use crate::run_error::RunError;
use crate::session::Session;

/// What the host sends: the signed metadata, its signature, and the image then golden trace.
pub struct Bundle<'b> {
    pub metadata: &'b [u8],
    pub signature: &'b [u8],
    pub payload: &'b [u8],
}

/// How a deployment went.
#[derive(Debug)]
pub struct Deployed {
    /// Every report, with the host's ms at which it came.
    pub reports: Vec<(u32, UpdateReport)>,
    pub outcome: Option<UpdateOutcome>,
    /// After a confirmation: a Hello for the new model opened a session, and one for the old
    /// model was refused (`ModelMismatch`). After a refusal: the old model's session is still
    /// open and a goal starts its episode (`mode` Running).
    pub new_model_accepted: bool,
    pub old_model_refused: bool,
    pub old_model_drives: bool,
    /// Begins resent after a silence.
    pub resends: u32,
    pub console: String,
}

/// Boots `cfg` (the firmware with the model `old`), then applies `updates` in order in the
/// same run (each bundle's model id beside it), checking after each which model the
/// controller speaks for; stops at the first that is not confirmed. `on_report` sees each
/// report as it comes, with the update's index.
pub fn deploy(
    cfg: &QemuConfig<'_>,
    old: ModelId,
    updates: &[(ModelId, Bundle<'_>)],
    timeout: Duration,
    mut on_report: impl FnMut(usize, u32, &UpdateReport),
) -> Result<Vec<Deployed>, RunError> {
    let mut s = Session::start(cfg, Duration::from_secs(30))?;
    let mut session = 1;
    let hello = s.host.hello(session, old)?;
    s.send(&hello)?;
    s.await_hello(20_000)?;
    let mut running = old;
    let mut out = Vec::new();
    for (i, (new, bundle)) in updates.iter().enumerate() {
        let d = one(
            &mut s,
            &mut session,
            running,
            *new,
            bundle,
            timeout,
            |ms, r| on_report(i, ms, r),
        )?;
        let confirmed = matches!(d.outcome, Some(UpdateOutcome::Confirmed { .. }));
        out.push(d);
        if !confirmed {
            break;
        }
        running = *new;
    }
    Ok(out)
}

fn one(
    s: &mut Session,
    session: &mut u32,
    old: ModelId,
    new: ModelId,
    bundle: &Bundle<'_>,
    timeout: Duration,
    mut on_report: impl FnMut(u32, &UpdateReport),
) -> Result<Deployed, RunError> {
    let mut sender = UpdateSender::new(bundle.metadata, bundle.signature, bundle.payload);
    let mut d = Deployed {
        reports: Vec::new(),
        outcome: None,
        new_model_accepted: false,
        old_model_refused: false,
        old_model_drives: false,
        resends: 0,
        console: String::new(),
    };
    let deadline = Instant::now() + timeout;
    let mut heard_at = s.ms();
    let mut keepalive_at = 0;
    while d.outcome.is_none() {
        if Instant::now() > deadline {
            return Err(HilError::UpdateTimedOut {
                stage: sender.stage().map(|st| st.to_string()),
                acked: sender.acked(),
                total: sender.total(),
                console: s.qemu.console(),
            }
            .into());
        }
        let now = s.ms();
        if now >= keepalive_at {
            s.keepalive([0.0; 5])?;
            keepalive_at = now + 50;
        }
        for p in sender.packets(&mut s.host)? {
            s.send(&p)?;
        }
        for m in s.tick()? {
            if let Uplink::Update(r) = m {
                heard_at = s.ms();
                d.reports.push((heard_at, r));
                on_report(heard_at, &r);
                if let Some(o) = sender.on_report(&r) {
                    d.outcome = Some(o);
                }
            }
        }
        // Nothing heard for a second (a lost packet either way): begin again, the
        // controller answers with the offset it has.
        if s.ms().saturating_sub(heard_at) > 1000 {
            sender.resend();
            d.resends += 1;
            heard_at = s.ms();
        }
    }
    match d.outcome {
        Some(UpdateOutcome::Confirmed { .. }) => {
            // The swapped controller: the old model's Hello is refused, the new one's opens.
            *session += 1;
            let hello = s.host.hello(*session, old)?;
            s.send(&hello)?;
            d.old_model_refused = watch(s, 2000, |m| {
                matches!(m, Uplink::Fault(FaultCode::ModelMismatch { .. }))
            })?;
            *session += 1;
            let id = *session;
            let hello = s.host.hello(id, new)?;
            s.send(&hello)?;
            d.new_model_accepted = watch(
                s,
                2000,
                |m| matches!(m, Uplink::Status(st) if st.session == id && st.faults & firmware_bridge::Faults::LINK_CLOSED == 0),
            )?;
        }
        _ => {
            let id = *session;
            let goal = s.host.goal(1, 3.0, 0.0)?;
            s.send(&goal)?;
            d.old_model_drives = watch(
                s,
                2000,
                |m| matches!(m, Uplink::Status(st) if st.session == id && st.mode == Mode::Running.code()),
            )?;
        }
    }
    d.console = s.qemu.console();
    Ok(d)
}

/// Ticks (with keepalives) for up to `ms` of host time until an uplink satisfies `want`.
fn watch(s: &mut Session, ms: u32, want: impl Fn(&Uplink) -> bool) -> Result<bool, RunError> {
    let until = s.ms() + ms;
    let mut keepalive_at = 0;
    while s.ms() < until {
        if s.ms() >= keepalive_at {
            s.keepalive([0.0; 5])?;
            keepalive_at = s.ms() + 50;
        }
        if s.tick()?.iter().any(&want) {
            return Ok(true);
        }
    }
    Ok(false)
}
