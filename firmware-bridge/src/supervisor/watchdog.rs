//! Freshness of every input the robot moves on. A source never heard from, or not heard from
//! within its deadline, is stale, and a stale source is a fault that stops the robot (as nav2's
//! collision monitor treats a source past its `source_timeout`).

use crate::time::{Duration, Instant};

/// The inputs the watchdog tracks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    /// A complete, valid frame the policy stepped on.
    Frame = 0,
    Odometry = 1,
    Heartbeat = 2,
    Lidar = 3,
}

impl Source {
    pub const ALL: [Source; 4] = [
        Source::Frame,
        Source::Odometry,
        Source::Heartbeat,
        Source::Lidar,
    ];
}

/// Deadline of each source.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Deadlines {
    /// The policy decides at 3 Hz; three missed decisions stop the robot.
    pub frame: Duration,
    pub odometry: Duration,
    pub heartbeat: Duration,
    pub lidar: Duration,
}

impl Default for Deadlines {
    fn default() -> Self {
        Deadlines {
            frame: Duration::from_millis(1000),
            odometry: Duration::from_millis(200),
            heartbeat: Duration::from_millis(500),
            lidar: Duration::from_millis(250),
        }
    }
}

impl Deadlines {
    pub fn of(&self, source: Source) -> Duration {
        match source {
            Source::Frame => self.frame,
            Source::Odometry => self.odometry,
            Source::Heartbeat => self.heartbeat,
            Source::Lidar => self.lidar,
        }
    }

    /// The longest deadline: after this much silence everything is stale.
    pub fn longest(&self) -> Duration {
        Source::ALL
            .iter()
            .map(|s| self.of(*s))
            .max()
            .unwrap_or(Duration::ZERO)
    }
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Watchdog {
    deadlines: Deadlines,
    last: [Option<Instant>; 4],
}

impl Watchdog {
    pub const fn new(deadlines: Deadlines) -> Self {
        Watchdog {
            deadlines,
            last: [None; 4],
        }
    }

    pub fn feed(&mut self, source: Source, now: Instant) {
        if let Some(slot) = self.last.get_mut(source as usize) {
            *slot = Some(now);
        }
    }

    /// Forgets a source, e.g. the last frame when a new episode starts.
    pub fn forget(&mut self, source: Source) {
        if let Some(slot) = self.last.get_mut(source as usize) {
            *slot = None;
        }
    }

    pub fn is_fresh(&self, source: Source, now: Instant) -> bool {
        match self.last.get(source as usize).copied().flatten() {
            Some(t) => now.since(t) <= self.deadlines.of(source),
            None => false,
        }
    }
}
