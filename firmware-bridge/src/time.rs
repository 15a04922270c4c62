//! Time as the caller injects it. The bridge never reads a clock: every `poll` is given `now`,
//! so a recorded run replays bit for bit.

/// A point in time, microseconds since an arbitrary epoch (the controller's boot).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Instant(u64);

/// A span of time in microseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Duration(u64);

/// What both are: a count of microseconds, saturating at its ends.
macro_rules! microseconds {
    ($t:ident) => {
        impl $t {
            pub const ZERO: $t = $t(0);

            pub const fn from_micros(us: u64) -> Self {
                $t(us)
            }

            pub const fn from_millis(ms: u64) -> Self {
                $t(ms.saturating_mul(1000))
            }

            pub const fn micros(self) -> u64 {
                self.0
            }
        }
    };
}

microseconds!(Instant);
microseconds!(Duration);

impl Instant {
    /// Time from `earlier` to `self`; zero if the clock went backwards (a caller bug, which
    /// then freezes the limiter rather than letting it jump).
    pub const fn since(self, earlier: Instant) -> Duration {
        Duration(self.0.saturating_sub(earlier.0))
    }

    pub const fn saturating_add(self, d: Duration) -> Instant {
        Instant(self.0.saturating_add(d.0))
    }
}

impl Duration {
    pub fn as_secs_f32(self) -> f32 {
        self.0 as f32 * 1e-6
    }

    /// The duration of `secs` seconds, saturating; NaN and negatives give zero.
    pub fn from_secs_f32(secs: f32) -> Self {
        if secs.is_nan() || secs <= 0.0 {
            Duration(0)
        } else {
            // `as` saturates on overflow and Inf.
            Duration((secs * 1e6) as u64)
        }
    }
}
