//! A blob the host cannot load: the firmware must refuse it too, say why on the link (the same
//! `BlobError` code and detail), and never command anything.

use std::time::Duration;

use firmware_bridge::wire::{blob_error_code, blob_error_name, FaultCode};
use policy_core::BlobError;
use serde_json::{json, Value};

use crate::qemu::QemuConfig;
use crate::run_error::RunError;
use crate::session::Session;

/// What the firmware did with a blob the host refused.
pub struct Refusal {
    pub board: &'static str,
    pub host_error: BlobError,
    /// The host error's wire code and detail.
    pub host_code: (u8, u32),
    /// Every `ModelInvalid` the firmware sent, in order.
    pub reported: Vec<(u8, u32)>,
    /// Commands the firmware sent (must be none).
    pub commands: usize,
    /// The firmware's `blob invalid` console line, if it printed one.
    pub console_line: Option<String>,
}

impl Refusal {
    /// Whether the firmware's first report is the host's error.
    pub fn same_error(&self) -> bool {
        self.reported.first() == Some(&self.host_code)
    }

    pub fn passed(&self) -> bool {
        self.same_error() && self.commands == 0
    }

    pub fn table(&self, label: &str) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "hil {label} on {}: the host refuses the blob: {}",
            self.board, self.host_error
        );
        match self.reported.first() {
            Some(&(c, d)) => {
                let _ = writeln!(
                    s,
                    "firmware reported on the link: ModelInvalid {} (code {c}, detail {d}){}",
                    blob_error_name(c),
                    if self.same_error() {
                        ", the same error"
                    } else {
                        ", NOT the host's error"
                    }
                );
            }
            None => {
                let _ = writeln!(s, "firmware reported nothing on the link");
            }
        }
        let _ = writeln!(
            s,
            "commands from the firmware: {} (must be 0)",
            self.commands
        );
        if let Some(line) = &self.console_line {
            let _ = writeln!(s, "firmware console: {line}");
        }
        s
    }

    pub fn json(&self) -> Value {
        let (code, detail) = self.host_code;
        json!({
            "board": self.board, "blob_refused": true,
            "host_error": self.host_error.to_string(),
            "host_code": {"code": code, "name": blob_error_name(code), "detail": detail},
            "reported": self.reported.iter()
                .map(|(c, d)| json!({"code": c, "name": blob_error_name(*c), "detail": d}))
                .collect::<Vec<_>>(),
            "same_error": self.same_error(), "commands": self.commands,
            "pass": self.passed(),
        })
    }
}

/// Opens a session with the firmware QEMU runs as `cfg` says (the refused blob in the board's
/// blob memory), the way a host would, goal and inputs included, and records what it reports:
/// at least a second of keepalives, then until the first `ModelInvalid` (10 s at most).
pub fn refusal(cfg: &QemuConfig<'_>, host_error: &BlobError) -> Result<Refusal, RunError> {
    const AT_LEAST_MS: u32 = 1000;
    const AT_MOST_MS: u32 = 11_000;
    let mut s = Session::start(cfg, Duration::from_secs(60))?;
    // None of this may move the robot.
    let mut open = vec![0u8];
    open.extend(s.host.hello(
        1,
        firmware_bridge::ModelId([0; firmware_bridge::identity::MODEL_ID_LEN]),
    )?);
    open.extend(s.host.goal(1, 5.0, 0.0)?);
    s.send(&open)?;
    let mut start = None;
    let mut last_keepalive = 0;
    loop {
        s.tick()?;
        let now = s.ms();
        let since = now.saturating_sub(*start.get_or_insert(now));
        let reported = s
            .uplinks
            .faults
            .iter()
            .any(|f| matches!(f, FaultCode::ModelInvalid { .. }));
        if (since >= AT_LEAST_MS && reported) || since >= AT_MOST_MS {
            break;
        }
        if now.saturating_sub(last_keepalive) >= 100 {
            s.keepalive([0.0; 5])?;
            last_keepalive = now;
        }
    }
    let console = s.qemu.console();
    let reported = s
        .uplinks
        .faults
        .iter()
        .filter_map(|f| match f {
            FaultCode::ModelInvalid { code, detail } => Some((*code, *detail)),
            _ => None,
        })
        .collect();
    Ok(Refusal {
        board: cfg.board.machine(),
        host_error: *host_error,
        host_code: blob_error_code(host_error),
        reported,
        commands: s.uplinks.commands.len(),
        console_line: console
            .lines()
            .find(|l| l.starts_with("blob invalid"))
            .map(str::to_string),
    })
}
