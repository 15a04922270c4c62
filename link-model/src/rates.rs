//! How often each kind of fault hits a packet, and the `--link-faults` spelling of it.

use std::fmt;

/// Per-packet probabilities, each in 0..=1 (what [`crate::FaultInjector`] throws its dice
/// against).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FaultRates {
    pub drop: f32,
    /// One bit flipped somewhere in the packet.
    pub corrupt: f32,
    pub duplicate: f32,
    /// Swapped with the next packet.
    pub reorder: f32,
    /// Held back 30 to 430 ms.
    pub delay: f32,
    /// Stray bytes before the packet.
    pub garbage: f32,
}

/// Why a `--link-faults` spec was refused.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RatesError {
    /// A comma-separated part without `=`.
    NotKeyValue {
        part: String,
    },
    /// A value that does not parse as a number in 0..=1.
    NotAProbability {
        key: String,
        value: String,
    },
    UnknownKey {
        key: String,
    },
}

impl fmt::Display for RatesError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RatesError::NotKeyValue { part } => {
                write!(f, "link fault `{part}`: expected key=probability")
            }
            RatesError::NotAProbability { key, value } => {
                write!(f, "link fault `{key}`: `{value}` is not a probability")
            }
            RatesError::UnknownKey { key } => {
                write!(f, "link fault `{key}`: known are {}", FaultRates::KEYS)
            }
        }
    }
}

impl std::error::Error for RatesError {}

impl FaultRates {
    /// The keys [`Self::parse`] knows, as its messages list them.
    pub const KEYS: &'static str = "drop, corrupt, duplicate, reorder, delay, garbage";

    /// Every kind of fault at rate `p`.
    pub const fn all(p: f32) -> Self {
        FaultRates {
            drop: p,
            corrupt: p,
            duplicate: p,
            reorder: p,
            delay: p,
            garbage: p,
        }
    }

    /// `drop=0.01,corrupt=0.001` (any subset of [`Self::KEYS`]; the rest stay 0).
    pub fn parse(s: &str) -> Result<Self, RatesError> {
        let mut f = FaultRates::default();
        for part in s.split(',').filter(|p| !p.is_empty()) {
            let (k, v) = part
                .split_once('=')
                .ok_or_else(|| RatesError::NotKeyValue {
                    part: part.to_owned(),
                })?;
            let p: f32 = v
                .parse()
                .ok()
                .filter(|p: &f32| (0.0..=1.0).contains(p))
                .ok_or_else(|| RatesError::NotAProbability {
                    key: k.to_owned(),
                    value: v.to_owned(),
                })?;
            let slot = match k {
                "drop" => &mut f.drop,
                "corrupt" => &mut f.corrupt,
                "duplicate" => &mut f.duplicate,
                "reorder" => &mut f.reorder,
                "delay" => &mut f.delay,
                "garbage" => &mut f.garbage,
                _ => return Err(RatesError::UnknownKey { key: k.to_owned() }),
            };
            *slot = p;
        }
        Ok(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_spec_parses_into_its_rates() {
        assert_eq!(
            FaultRates::parse("drop=0.1,corrupt=0.01").unwrap(),
            FaultRates {
                drop: 0.1,
                corrupt: 0.01,
                ..FaultRates::default()
            }
        );
        assert_eq!(
            FaultRates::parse("delay=0.5,reorder=0.25,duplicate=1,garbage=0").unwrap(),
            FaultRates {
                delay: 0.5,
                reorder: 0.25,
                duplicate: 1.0,
                ..FaultRates::default()
            }
        );
        assert_eq!(FaultRates::parse("").unwrap(), FaultRates::default());
        let spec = "drop=0.2,corrupt=0.2,duplicate=0.2,reorder=0.2,delay=0.2,garbage=0.2";
        assert_eq!(FaultRates::parse(spec).unwrap(), FaultRates::all(0.2));
    }

    #[test]
    fn a_bad_spec_is_refused_naming_the_part() {
        for (spec, message) in [
            ("drop", "link fault `drop`: expected key=probability"),
            ("drop=2", "link fault `drop`: `2` is not a probability"),
            (
                "corrupt=-0.1",
                "link fault `corrupt`: `-0.1` is not a probability",
            ),
            (
                "delay=NaN",
                "link fault `delay`: `NaN` is not a probability",
            ),
            (
                "jitter=0.1",
                "link fault `jitter`: known are drop, corrupt, duplicate, reorder, delay, garbage",
            ),
        ] {
            assert_eq!(
                FaultRates::parse(spec).unwrap_err().to_string(),
                message,
                "{spec}"
            );
        }
    }
}
