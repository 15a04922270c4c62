//! The decision clock: the controller, not the host, decides when the policy steps.
//!
//! The host sends observations at sensor rate (a lidar's 10 Hz scans, a camera's frames), each
//! with an id; the controller keeps the freshest complete one and decides at the agent's period
//! on it, with the latest odometry. The rule (firmware-bridge/README.md, "Link rules"):
//!
//! - Decision `k` of an episode is **due** at `start + k * period` (`start`: the moment the
//!   episode's goal was accepted). The schedule is fixed: a decision taken late does not move
//!   the next one, so the agent keeps its rate.
//! - It is **taken** at the first moment in `[due, due + grace]` when a complete observation
//!   exists that is newer than the last one stepped on and whose completion (on the
//!   controller's clock) is at most `max_age` ago, and the supervisor is not forcing a stop.
//!   A camera slower than the bound allows (3 Hz against 250 ms) is then caught by the window:
//!   whatever its phase, its next frame arrives within one camera period of the due time.
//! - It is **missed** at the end of the window: counted, reported, and the robot keeps its last
//!   target until the frame watchdog stops it, as before.
//!
//! [`DecisionClock`] holds only the schedule; what an observation is and where it lies is the
//! controller's business.

use crate::time::{Duration, Instant};
use crate::wire::MissReason;

/// When and on what the controller decides.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DecisionConfig {
    /// The agent's period: 333,333 us, the paper's 3 Hz (exactly 10 ticks of a 30 Hz
    /// simulation, so the deployed loop decides on the ticks the trainer did).
    pub period: Duration,
    /// The oldest observation a decision may use, measured from its completion on the
    /// controller's clock.
    pub max_age: Duration,
    /// How long after its due time a decision may still wait for a fresh observation.
    /// Must be shorter than `period` (it is clamped to `period - 1 us`).
    pub grace: Duration,
}

impl Default for DecisionConfig {
    fn default() -> Self {
        DecisionConfig {
            period: Duration::from_micros(333_333),
            max_age: Duration::from_millis(250),
            grace: Duration::from_millis(100),
        }
    }
}

impl DecisionConfig {
    /// The window, never reaching the next due time (and the period at least 1 us).
    fn sanitized(self) -> Self {
        let period = Duration::from_micros(self.period.micros().max(1));
        let grace = Duration::from_micros(self.grace.micros().min(period.micros() - 1));
        DecisionConfig {
            period,
            max_age: self.max_age,
            grace,
        }
    }
}

/// A complete observation waiting for a decision: its id and when it completed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Held {
    pub id: u32,
    pub completed: Instant,
}

/// What the clock says at a moment.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// No episode running, not yet due, or due and still waiting within the window.
    Wait,
    /// Decision `index` is due now, on the held observation, `age` old.
    Due { index: u32, age: Duration },
    /// Decisions `first..first + count` were missed (their windows closed); the clock has
    /// moved on to the next one.
    Missed {
        first: u32,
        count: u32,
        reason: MissReason,
    },
}

/// The schedule of the running episode's decisions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DecisionClock {
    config: DecisionConfig,
    /// The next decision's index and due time, while an episode runs.
    next: Option<(u32, Instant)>,
}

/// Whether `id` comes after `last` in wrapping serial-number order (RFC 1982).
pub fn newer(id: u32, last: u32) -> bool {
    (id.wrapping_sub(last) as i32) > 0
}

impl DecisionClock {
    pub fn new(config: DecisionConfig) -> Self {
        DecisionClock {
            config: config.sanitized(),
            next: None,
        }
    }

    pub fn config(&self) -> &DecisionConfig {
        &self.config
    }

    /// An episode starts at `now`: its first decision is due at once.
    pub fn start(&mut self, now: Instant) {
        self.next = Some((0, now));
    }

    /// The episode is over: no decision is due until the next start.
    pub fn stop(&mut self) {
        self.next = None;
    }

    /// The next decision's index and due time.
    pub fn next_due(&self) -> Option<(u32, Instant)> {
        self.next
    }

    /// Whether `held` may be decided on at `now`: complete at most `max_age` ago (and not in
    /// the future: a clock that went backwards makes nothing fresh).
    pub fn is_fresh(&self, held: &Held, now: Instant) -> bool {
        now.micros() >= held.completed.micros() && now.since(held.completed) <= self.config.max_age
    }

    /// The verdict at `now` for the held observation (already known newer than the last one
    /// stepped on), with `forced` true while the supervisor forces a stop. A `Missed` verdict
    /// moves the schedule on; a `Due` one waits for [`Self::taken`].
    pub fn check(&mut self, held: Option<&Held>, forced: bool, now: Instant) -> Outcome {
        let Some((index, due)) = self.next else {
            return Outcome::Wait;
        };
        if now.micros() < due.micros() {
            return Outcome::Wait;
        }
        let fresh = held.filter(|h| self.is_fresh(h, now));
        if let (Some(h), false) = (fresh, forced) {
            return Outcome::Due {
                index,
                age: now.since(h.completed),
            };
        }
        let window_end = due.micros().saturating_add(self.config.grace.micros());
        if now.micros() <= window_end {
            return Outcome::Wait;
        }
        // Every decision whose window has closed by now is missed: after an outage, several.
        let period = self.config.period.micros();
        let late = now.micros() - window_end;
        let count = u32::try_from(late.div_ceil(period))
            .unwrap_or(u32::MAX)
            .max(1);
        let next_due = due
            .micros()
            .saturating_add(period.saturating_mul(u64::from(count)));
        self.next = Some((index.wrapping_add(count), Instant::from_micros(next_due)));
        Outcome::Missed {
            first: index,
            count,
            reason: if forced {
                MissReason::ForcedStop
            } else {
                MissReason::NoFreshObservation
            },
        }
    }

    /// The due decision was taken: the next one is due one period after this one was.
    pub fn taken(&mut self) {
        if let Some((index, due)) = self.next {
            let next_due = due.micros().saturating_add(self.config.period.micros());
            self.next = Some((index.wrapping_add(1), Instant::from_micros(next_due)));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(t: u64) -> Instant {
        Instant::from_millis(t)
    }

    fn clock() -> DecisionClock {
        DecisionClock::new(DecisionConfig {
            period: Duration::from_millis(300),
            max_age: Duration::from_millis(250),
            grace: Duration::from_millis(100),
        })
    }

    #[test]
    fn nothing_is_due_before_an_episode_or_its_due_time() {
        let mut c = clock();
        let h = Held {
            id: 1,
            completed: ms(0),
        };
        assert_eq!(c.check(Some(&h), false, ms(0)), Outcome::Wait);
        c.start(ms(10));
        assert_eq!(c.check(Some(&h), false, ms(9)), Outcome::Wait);
        let due = c.check(Some(&h), false, ms(10));
        assert_eq!(
            due,
            Outcome::Due {
                index: 0,
                age: Duration::from_millis(10)
            }
        );
        c.taken();
        assert_eq!(c.next_due(), Some((1, ms(310))));
        c.stop();
        assert_eq!(c.check(Some(&h), false, ms(400)), Outcome::Wait);
    }

    #[test]
    fn a_late_observation_within_the_window_is_taken_and_the_schedule_keeps_its_phase() {
        let mut c = clock();
        c.start(ms(0));
        // Due at 0, the only observation completed 260 ms before: too old; wait.
        let old = Held {
            id: 1,
            completed: Instant::from_micros(0),
        };
        c.check(Some(&old), false, ms(0));
        c.taken();
        let stale = Held {
            id: 2,
            completed: ms(40),
        };
        assert_eq!(c.check(Some(&stale), false, ms(300)), Outcome::Wait);
        // A new one arrives 60 ms into the window: taken at once.
        let fresh = Held {
            id: 3,
            completed: ms(360),
        };
        assert!(matches!(
            c.check(Some(&fresh), false, ms(360)),
            Outcome::Due { index: 1, .. }
        ));
        c.taken();
        assert_eq!(c.next_due(), Some((2, ms(600))));
    }

    #[test]
    fn a_closed_window_is_a_miss_and_an_outage_misses_every_decision_in_it() {
        let mut c = clock();
        c.start(ms(0));
        assert_eq!(c.check(None, false, ms(100)), Outcome::Wait);
        assert_eq!(
            c.check(None, false, ms(101)),
            Outcome::Missed {
                first: 0,
                count: 1,
                reason: MissReason::NoFreshObservation
            }
        );
        assert_eq!(c.next_due(), Some((1, ms(300))));
        // Silent until 1000 ms: the windows of 1 (300-400), 2 (600-700) and 3 (900-1000)
        // closed... 3's closes only after 1000.
        assert_eq!(
            c.check(None, true, ms(1000)),
            Outcome::Missed {
                first: 1,
                count: 2,
                reason: MissReason::ForcedStop
            }
        );
        assert_eq!(c.next_due(), Some((3, ms(900))));
    }

    #[test]
    fn a_forced_stop_withholds_a_fresh_observation() {
        let mut c = clock();
        c.start(ms(0));
        let h = Held {
            id: 1,
            completed: ms(0),
        };
        assert_eq!(c.check(Some(&h), true, ms(50)), Outcome::Wait);
        assert!(matches!(
            c.check(Some(&h), false, ms(60)),
            Outcome::Due { index: 0, .. }
        ));
    }

    #[test]
    fn the_window_never_reaches_the_next_decision() {
        let c = DecisionClock::new(DecisionConfig {
            period: Duration::from_millis(100),
            max_age: Duration::from_millis(50),
            grace: Duration::from_millis(500),
        });
        assert_eq!(c.config().grace, Duration::from_micros(99_999));
        let z = DecisionClock::new(DecisionConfig {
            period: Duration::ZERO,
            max_age: Duration::ZERO,
            grace: Duration::ZERO,
        });
        assert_eq!(z.config().period, Duration::from_micros(1));
    }

    #[test]
    fn serial_order_wraps() {
        assert!(newer(1, 0) && newer(0, u32::MAX) && !newer(5, 5) && !newer(4, 5));
    }
}
