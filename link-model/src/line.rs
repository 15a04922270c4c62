//! The physical line under the packets: a UART at a baud rate (8N1: 10 line bits a byte, so
//! bytes take time and queue behind each other), independent bit errors at a bit error rate
//! (so a long packet fails more often than a short one), and bursts after Gilbert and Elliott:
//! a two-state chain stepped once per packet, whose bad state turns the whole packet into
//! noise (mean burst length and mean gap in packets, so the average loss is
//! `burst / (burst + gap)`). `--link baud=115200,ber=1e-6,burst=10,gap=490` spells it.

use std::fmt;

use seeded::Rng;

/// Line bits a byte takes on an 8N1 UART: start, eight data, stop.
pub const BITS_PER_BYTE: u64 = 10;

/// What the line is: its speed and its errors.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LineSpec {
    /// Bits per second; `None`: bytes take no time (the instant pipe).
    pub baud: Option<u32>,
    /// Probability that any one line bit is flipped, independently.
    pub ber: f64,
    /// Gilbert-Elliott bursts: mean burst length and mean gap, in packets (`None`: no
    /// bursts).
    pub bursts: Option<Bursts>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bursts {
    /// Mean packets per burst (at least 1).
    pub burst: f64,
    /// Mean packets between bursts (at least 1).
    pub gap: f64,
}

impl Bursts {
    /// The long-run fraction of packets a burst destroys.
    pub fn loss(&self) -> f64 {
        self.burst / (self.burst + self.gap)
    }
}

/// Why a `--link` spec was refused.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum LineError {
    NotKeyValue {
        part: String,
    },
    BadValue {
        key: String,
        value: String,
        want: &'static str,
    },
    UnknownKey {
        key: String,
    },
    /// `burst` without `gap` or the other way round.
    HalfBurst,
}

impl fmt::Display for LineError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LineError::NotKeyValue { part } => write!(f, "link `{part}`: expected key=value"),
            LineError::BadValue { key, value, want } => {
                write!(f, "link `{key}`: `{value}` is not {want}")
            }
            LineError::UnknownKey { key } => {
                write!(f, "link `{key}`: known are {}", LineSpec::KEYS)
            }
            LineError::HalfBurst => write!(f, "link: `burst` and `gap` go together"),
        }
    }
}

impl std::error::Error for LineError {}

impl LineSpec {
    pub const KEYS: &'static str = "baud, ber, burst, gap";

    /// `baud=115200,ber=1e-6,burst=10,gap=490` (any subset; `burst` and `gap` together).
    pub fn parse(s: &str) -> Result<Self, LineError> {
        let mut spec = LineSpec::default();
        let (mut burst, mut gap) = (None, None);
        for part in s.split(',').filter(|p| !p.is_empty()) {
            let (k, v) = part.split_once('=').ok_or_else(|| LineError::NotKeyValue {
                part: part.to_owned(),
            })?;
            let bad = |want| LineError::BadValue {
                key: k.to_owned(),
                value: v.to_owned(),
                want,
            };
            match k {
                "baud" => {
                    let b: u32 = v
                        .parse()
                        .ok()
                        .filter(|b| *b > 0)
                        .ok_or(bad("a positive integer"))?;
                    spec.baud = Some(b);
                }
                "ber" => {
                    spec.ber = v
                        .parse()
                        .ok()
                        .filter(|p: &f64| (0.0..1.0).contains(p))
                        .ok_or(bad("a probability below 1"))?;
                }
                "burst" | "gap" => {
                    let n: f64 = v
                        .parse()
                        .ok()
                        .filter(|n: &f64| n.is_finite() && *n >= 1.0)
                        .ok_or(bad("a mean of at least 1 packet"))?;
                    if k == "burst" {
                        burst = Some(n);
                    } else {
                        gap = Some(n);
                    }
                }
                _ => return Err(LineError::UnknownKey { key: k.to_owned() }),
            }
        }
        spec.bursts = match (burst, gap) {
            (Some(burst), Some(gap)) => Some(Bursts { burst, gap }),
            (None, None) => None,
            _ => return Err(LineError::HalfBurst),
        };
        Ok(spec)
    }

    /// Microseconds `bytes` bytes take on the line (0 without a baud rate).
    pub fn transmit_us(&self, bytes: usize) -> u64 {
        match self.baud {
            Some(b) => (bytes as u64 * BITS_PER_BYTE * 1_000_000).div_ceil(u64::from(b)),
            None => 0,
        }
    }
}

/// One direction of the line in simulated time: transmissions queue, take their time, pick up
/// bit errors and bursts, and arrive whole when their last byte has.
pub struct Line {
    pub spec: LineSpec,
    rng: Rng,
    /// When the line is free again (us).
    busy_until: u64,
    /// Transmissions on their way: (arrival in us, bytes).
    in_flight: std::collections::VecDeque<(u64, Vec<u8>)>,
    /// Line bits until the next bit error.
    to_next_error: u64,
    /// The Gilbert-Elliott chain is in its bad state.
    in_burst: bool,
    /// [bits flipped, packets destroyed by a burst].
    pub injected: [u64; 2],
}

impl Line {
    pub fn new(spec: LineSpec, rng: Rng) -> Self {
        let mut line = Line {
            spec,
            rng,
            busy_until: 0,
            in_flight: Default::default(),
            to_next_error: 0,
            in_burst: false,
            injected: [0; 2],
        };
        line.to_next_error = line.draw_gap();
        line
    }

    /// Bits until the next error: geometric with the bit error rate, so errors are
    /// independent per bit however the bits are grouped into packets.
    fn draw_gap(&mut self) -> u64 {
        let p = self.spec.ber;
        if p <= 0.0 {
            return u64::MAX;
        }
        // u in (0, 1] on a 2^-53 grid: its log is finite, and rates down to 1e-12 resolve.
        let u = ((self.rng.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64;
        let n = (u.ln() / (-p).ln_1p()).floor();
        if n.is_finite() && n < u64::MAX as f64 {
            n as u64
        } else {
            u64::MAX
        }
    }

    /// How long bytes sent at `now` (us) wait for the line to be free.
    pub fn backlog_us(&self, now: u64) -> u64 {
        self.busy_until.saturating_sub(now)
    }

    /// When `bytes` bytes sent at `now` would have arrived.
    pub fn arrival_us(&self, now: u64, bytes: usize) -> u64 {
        self.busy_until.max(now) + self.spec.transmit_us(bytes)
    }

    /// Puts one packet (or whatever the packet-level faults made of it) on the line at `now`.
    pub fn transmit(&mut self, now: u64, mut bytes: Vec<u8>) {
        if bytes.is_empty() {
            return;
        }
        let arrival = self.arrival_us(now, bytes.len());
        self.busy_until = arrival;
        if let Some(b) = self.spec.bursts {
            // One step of the chain per packet: bad turns good with 1/burst, good turns bad
            // with 1/gap, so bursts last `burst` packets on average, gaps `gap`.
            self.in_burst = if self.in_burst {
                !self.rng.chance((1.0 / b.burst) as f32)
            } else {
                self.rng.chance((1.0 / b.gap) as f32)
            };
            if self.in_burst {
                self.injected[1] += 1;
                for byte in bytes.iter_mut() {
                    *byte = self.rng.next_u64() as u8;
                }
            }
        }
        let bits = bytes.len() as u64 * BITS_PER_BYTE;
        let mut at = 0u64;
        while self.to_next_error < bits - at {
            at += self.to_next_error;
            // A data bit is flipped as it is; a start or stop bit error garbles the byte's
            // framing, which the receiver sees as a wrong byte too.
            let (byte, bit) = ((at / BITS_PER_BYTE) as usize, at % BITS_PER_BYTE);
            let data_bit = bit.saturating_sub(1).min(7);
            if let Some(b) = bytes.get_mut(byte) {
                *b ^= 1 << data_bit;
            }
            self.injected[0] += 1;
            at += 1;
            self.to_next_error = self.draw_gap();
        }
        self.to_next_error -= bits - at;
        self.in_flight.push_back((arrival, bytes));
    }

    /// Moves every transmission that has arrived by `now` (us) onto `out`, in order.
    pub fn deliver(&mut self, now: u64, out: &mut Vec<u8>) {
        while let Some((t, _)) = self.in_flight.front() {
            if *t > now {
                break;
            }
            if let Some((_, bytes)) = self.in_flight.pop_front() {
                out.extend(bytes);
            }
        }
    }

    /// An outage: nothing on the line arrives.
    pub fn cut(&mut self) {
        self.in_flight.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_spec_parses_and_a_bad_one_is_refused_by_name() {
        let s = LineSpec::parse("baud=115200,ber=1e-6,burst=10,gap=490").unwrap();
        assert_eq!(s.baud, Some(115_200));
        assert_eq!(s.ber, 1e-6);
        assert_eq!(
            s.bursts,
            Some(Bursts {
                burst: 10.0,
                gap: 490.0
            })
        );
        assert!((s.bursts.unwrap().loss() - 0.02).abs() < 1e-12);
        assert_eq!(LineSpec::parse("").unwrap(), LineSpec::default());
        for (spec, message) in [
            ("baud", "link `baud`: expected key=value"),
            ("baud=0", "link `baud`: `0` is not a positive integer"),
            ("ber=1", "link `ber`: `1` is not a probability below 1"),
            (
                "burst=0.5,gap=4",
                "link `burst`: `0.5` is not a mean of at least 1 packet",
            ),
            ("burst=10", "link: `burst` and `gap` go together"),
            (
                "parity=even",
                "link `parity`: known are baud, ber, burst, gap",
            ),
        ] {
            assert_eq!(
                LineSpec::parse(spec).unwrap_err().to_string(),
                message,
                "{spec}"
            );
        }
    }

    #[test]
    fn bytes_take_ten_bits_each_and_queue_behind_each_other() {
        let spec = LineSpec::parse("baud=115200").unwrap();
        // 1152 bytes are 11,520 bits: exactly 100 ms.
        assert_eq!(spec.transmit_us(1152), 100_000);
        let mut line = Line::new(spec, Rng::new(1));
        line.transmit(0, vec![1; 1152]);
        line.transmit(0, vec![2; 1152]);
        assert_eq!(line.backlog_us(0), 200_000);
        let mut out = Vec::new();
        line.deliver(99_999, &mut out);
        assert!(out.is_empty());
        line.deliver(100_000, &mut out);
        assert_eq!(out, vec![1; 1152]);
        line.deliver(199_999, &mut out);
        assert_eq!(out.len(), 1152);
        line.deliver(200_000, &mut out);
        assert_eq!(out.len(), 2304);
        // A packet sent once the line is idle again waits for nothing.
        assert_eq!(line.arrival_us(500_000, 1152), 600_000);
    }

    /// Fraction of `n`-byte packets that arrive changed at bit error rate `ber`.
    fn failed(ber: f64, n: usize, packets: usize) -> f64 {
        let spec = LineSpec {
            ber,
            ..LineSpec::default()
        };
        let mut line = Line::new(spec, Rng::new(7));
        let mut bad = 0;
        for _ in 0..packets {
            line.transmit(0, vec![0x55; n]);
            let mut out = Vec::new();
            line.deliver(0, &mut out);
            bad += usize::from(out.iter().any(|&b| b != 0x55));
        }
        bad as f64 / packets as f64
    }

    #[test]
    fn long_packets_fail_more_at_the_same_bit_error_rate() {
        let ber = 1e-5;
        for n in [14usize, 160, 6200] {
            let want: f64 = 1.0 - (1.0f64 - ber).powf((n as u64 * BITS_PER_BYTE) as f64);
            let got = failed(ber, n, 20_000);
            // Binomial: within 4 standard deviations.
            let sd = (want * (1.0 - want) / 20_000.0f64).sqrt();
            assert!(
                (got - want).abs() <= 4.0 * sd + 1e-4,
                "{n} bytes: {got} vs {want}"
            );
        }
        assert_eq!(failed(0.0, 6200, 100), 0.0);
    }

    #[test]
    fn bursts_lose_their_share_of_packets_in_runs_of_their_mean_length() {
        let spec = LineSpec::parse("burst=10,gap=490").unwrap();
        let mut line = Line::new(spec, Rng::new(3));
        let (mut lost, mut runs, mut prev) = (0u64, 0u64, false);
        let n = 200_000;
        for _ in 0..n {
            line.transmit(0, vec![0; 8]);
            let mut out = Vec::new();
            line.deliver(0, &mut out);
            let hit = line.in_burst;
            lost += u64::from(hit);
            runs += u64::from(hit && !prev);
            prev = hit;
        }
        let loss = lost as f64 / n as f64;
        let mean_run = lost as f64 / runs as f64;
        assert!((loss - 0.02).abs() < 0.004, "loss {loss}");
        assert!((mean_run - 10.0).abs() < 1.5, "mean burst {mean_run}");
        assert_eq!(line.injected[1], lost);
    }
}
