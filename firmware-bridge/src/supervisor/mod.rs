//! The safety supervisor: every command to the wheels passes through it. It decides from the
//! policy's latest target, the watchdog, the lidar zones and the limiter, in that order:
//!
//! 1. No running episode, a closed link or any stale source: the target is zero (a
//!    controlled stop at the deceleration limits).
//! 2. The lidar zones remove forward motion (stop) or scale the command (slowdown).
//! 3. The limiter brings the command towards the target within the velocity and
//!    acceleration limits.

mod lidar;
mod limiter;
mod watchdog;

pub use lidar::{Assessment, Zone, Zones};
pub use limiter::{Limiter, Limits};
pub use watchdog::{Deadlines, Source, Watchdog};

use crate::time::Instant;
use crate::wire::LidarSummary;

/// Reasons the supervisor holds or limits the robot, as bits (they travel in `Status`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Faults(pub u16);

impl Faults {
    pub const FRAME_STALE: u16 = 1 << 0;
    pub const ODOMETRY_STALE: u16 = 1 << 1;
    pub const HEARTBEAT_STALE: u16 = 1 << 2;
    pub const LIDAR_STALE: u16 = 1 << 3;
    pub const LINK_CLOSED: u16 = 1 << 4;
    pub const STOP_ZONE: u16 = 1 << 5;
    pub const SLOWDOWN_ZONE: u16 = 1 << 6;

    /// Every watchdog source's stale bit: what a stop by the watchdog carries.
    pub const STALE: u16 = {
        let mut bits = 0;
        let mut i = 0;
        while i < Source::ALL.len() {
            bits |= Self::stale_bit(Source::ALL[i]);
            i += 1;
        }
        bits
    };

    pub const fn stale_bit(source: Source) -> u16 {
        match source {
            Source::Frame => Self::FRAME_STALE,
            Source::Odometry => Self::ODOMETRY_STALE,
            Source::Heartbeat => Self::HEARTBEAT_STALE,
            Source::Lidar => Self::LIDAR_STALE,
        }
    }

    pub const fn contains(self, bits: u16) -> bool {
        self.0 & bits == bits
    }

    /// Whether any of these force a stop (the zone bits only limit).
    pub const fn stops(self) -> bool {
        self.0 & !(Self::STOP_ZONE | Self::SLOWDOWN_ZONE) != 0
    }
}

/// Everything the supervisor is configured with.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SupervisorConfig {
    pub limits: Limits,
    pub deadlines: Deadlines,
    pub zones: Zones,
}

impl SupervisorConfig {
    /// Longest time from the last input to a standstill: the longest deadline, then a stop
    /// from full speed at the deceleration limits.
    pub fn time_to_stop_secs(&self) -> f32 {
        self.deadlines.longest().as_secs_f32() + self.limits.sanitized().stop_time_secs()
    }
}

/// One supervised output.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Supervised {
    pub v: f32,
    pub w: f32,
    pub faults: Faults,
}

#[derive(Clone, Debug)]
pub struct Supervisor {
    config: SupervisorConfig,
    watchdog: Watchdog,
    limiter: Limiter,
    scan: Option<LidarSummary>,
}

impl Supervisor {
    pub fn new(config: SupervisorConfig) -> Self {
        Supervisor {
            config,
            watchdog: Watchdog::new(config.deadlines),
            limiter: Limiter::new(config.limits),
            scan: None,
        }
    }

    pub fn config(&self) -> &SupervisorConfig {
        &self.config
    }

    pub fn feed(&mut self, source: Source, now: Instant) {
        self.watchdog.feed(source, now);
    }

    pub fn forget(&mut self, source: Source) {
        self.watchdog.forget(source);
    }

    pub fn is_fresh(&self, source: Source, now: Instant) -> bool {
        self.watchdog.is_fresh(source, now)
    }

    pub fn set_scan(&mut self, scan: LidarSummary, now: Instant) {
        self.scan = Some(scan);
        self.watchdog.feed(Source::Lidar, now);
    }

    /// Faults at `now`, before any command is computed.
    pub fn faults(&self, link_open: bool, now: Instant) -> Faults {
        let mut bits = 0;
        for s in Source::ALL {
            if !self.watchdog.is_fresh(s, now) {
                bits |= Faults::stale_bit(s);
            }
        }
        if !link_open {
            bits |= Faults::LINK_CLOSED;
        }
        Faults(bits)
    }

    /// The command for `now`. `target` is the policy's latest velocity, `None` when no episode
    /// runs.
    pub fn update(
        &mut self,
        target: Option<(f32, f32)>,
        link_open: bool,
        now: Instant,
    ) -> Supervised {
        let mut faults = self.faults(link_open, now);
        let mut target = match target {
            Some(t) if !faults.stops() => t,
            _ => (0.0, 0.0),
        };
        if let (Some(scan), true) = (&self.scan, self.watchdog.is_fresh(Source::Lidar, now)) {
            let a = self.config.zones.assess(scan);
            faults.0 |= match a {
                Assessment::Clear => 0,
                Assessment::Slowdown => Faults::SLOWDOWN_ZONE,
                Assessment::Stop => Faults::STOP_ZONE,
            };
            target = self.config.zones.apply(a, target);
        }
        let (v, w) = self.limiter.step(target, now);
        Supervised { v, w, faults }
    }
}
