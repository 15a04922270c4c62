//! The stable-toolchain fuzzer: seeded mutations of a seed corpus, each input run under
//! `catch_unwind`. No coverage feedback (that is cargo-fuzz's job on nightly), but the same
//! targets, the same seeds, and structure-aware inputs: blobs are re-sealed by the target,
//! link inputs are edit scripts over a real session whose byte edits re-seal the CRC.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::time::{Duration, Instant};

use seeded::Rng;

/// Applies the edit script `script` to `packets` (framed, as the host sent them). Each op is
/// five bytes `[op, packet, pos_lo, pos_hi, value]`; `op & 7` picks the edit, `op & 0x80`
/// leaves the CRC as the edit left it (so it is refused as corrupt).
pub fn edit_session(packets: &[Vec<u8>], script: &[u8]) -> Vec<Vec<u8>> {
    let mut unframed: Vec<Vec<u8>> = packets.iter().map(|p| unframe(p)).collect();
    let mut raw = vec![false; unframed.len()];
    for op in script.chunks_exact(5) {
        if unframed.is_empty() {
            break;
        }
        let i = op[1] as usize % unframed.len();
        let pos = u16::from_le_bytes([op[2], op[3]]) as usize;
        let value = op[4];
        let len = unframed[i].len().max(1);
        match op[0] & 7 {
            0 => {
                if let Some(b) = unframed[i].get_mut(pos % len) {
                    *b ^= value.max(1);
                }
            }
            1 => {
                if let Some(b) = unframed[i].get_mut(pos % len) {
                    *b = value;
                }
            }
            2 => {
                let p = unframed[i].clone();
                unframed.insert(i, p);
                raw.insert(i, raw[i]);
            }
            3 => {
                unframed.remove(i);
                raw.remove(i);
                continue;
            }
            4 => {
                let j = (i + 1) % unframed.len();
                unframed.swap(i, j);
                raw.swap(i, j);
            }
            5 => unframed[i].truncate(pos % len),
            6 => unframed[i].insert(pos % len, value),
            _ => {
                let n = unframed[i].len();
                let at = pos % len;
                if n > at + 4 {
                    unframed[i][at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
                }
            }
        }
        raw[i] = op[0] & 0x80 != 0;
    }
    unframed
        .iter()
        .zip(&raw)
        .map(|(p, &raw)| if raw { frame(p) } else { frame(&reseal(p)) })
        .collect()
}

fn unframe(framed: &[u8]) -> Vec<u8> {
    let mut buf = framed
        .get(..framed.len().saturating_sub(1))
        .unwrap_or(&[])
        .to_vec();
    let n = firmware_bridge::framing::decode_in_place(&mut buf).unwrap_or(0);
    buf.truncate(n);
    buf
}

/// The packet with its last four bytes replaced by the CRC of the rest.
fn reseal(packet: &[u8]) -> Vec<u8> {
    let mut p = packet.to_vec();
    if let Some(n) = p.len().checked_sub(firmware_bridge::crc::CRC_LEN) {
        let crc = firmware_bridge::crc::crc32(&p[..n]);
        p[n..].copy_from_slice(&crc.to_le_bytes());
    }
    p
}

fn frame(packet: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8; firmware_bridge::framing::max_encoded_len(packet.len()) + 1];
    let n = firmware_bridge::framing::encode(packet, &mut out).unwrap_or(0);
    out.truncate(n);
    out
}

const INTERESTING: [u32; 10] = [
    0,
    1,
    2,
    0x7F,
    0x80,
    0xFF,
    0x7FFF,
    0xFFFF,
    0x7FFF_FFFF,
    0xFFFF_FFFF,
];

/// One input: a seed with one to eight byte-level edits, or a splice of two seeds.
pub fn mutate(rng: &mut Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    let mut b = seeds[rng.below(seeds.len())].clone();
    for _ in 0..1 + rng.below(8) {
        let len = b.len();
        match rng.below(9) {
            0 if len > 0 => {
                let at = rng.below(len);
                b[at] ^= 1 << rng.below(8);
            }
            1 if len > 0 => {
                let at = rng.below(len);
                b[at] = rng.next_u64() as u8;
            }
            2 if len >= 4 => {
                let at = rng.below(len - 3);
                let v = INTERESTING[rng.below(INTERESTING.len())];
                b[at..at + 4].copy_from_slice(&v.to_le_bytes());
            }
            3 => {
                let at = rng.below(len + 1);
                let n = 1 + rng.below(16);
                let bytes: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
                b.splice(at..at, bytes);
            }
            4 if len > 0 => {
                let at = rng.below(len);
                let n = 1 + rng.below((len - at).min(64));
                b.drain(at..at + n);
            }
            5 if len > 0 => {
                let at = rng.below(len);
                let n = 1 + rng.below((len - at).min(64));
                let copy = b[at..at + n].to_vec();
                let to = rng.below(len + 1);
                b.splice(to..to, copy);
            }
            6 if len > 0 => b.truncate(rng.below(len)),
            7 => {
                let other = &seeds[rng.below(seeds.len())];
                let cut = rng.below(len + 1);
                let from = rng.below(other.len() + 1);
                b.truncate(cut);
                b.extend_from_slice(&other[from..]);
            }
            _ if len > 0 => {
                let at = rng.below(len);
                b[at] = b[at].wrapping_add(1 + rng.below(4) as u8);
            }
            _ => b.push(rng.next_u64() as u8),
        }
    }
    b
}

/// What a run did.
#[derive(Clone, Debug, Default)]
pub struct Report {
    pub inputs: u64,
    pub panics: u64,
    pub elapsed: Duration,
    /// The first input that panicked, to reproduce it.
    pub first_panic: Option<Vec<u8>>,
}

impl Report {
    pub fn per_second(&self) -> f64 {
        self.inputs as f64 / self.elapsed.as_secs_f64().max(1e-9)
    }

    /// The run of `target` as one JSON line (what `fuzz_stable` prints and CI collects).
    pub fn json_line(&self, target: &str) -> String {
        format!(
            "{{\"target\":\"{target}\",\"inputs\":{},\"panics\":{},\"seconds\":{:.1},\"inputs_per_s\":{:.0}}}",
            self.inputs,
            self.panics,
            self.elapsed.as_secs_f64(),
            self.per_second()
        )
    }
}

/// How long a run goes.
#[derive(Clone, Copy, Debug)]
pub enum Budget {
    Inputs(u64),
    Time(Duration),
}

/// Runs `target` on every seed, then on mutations of them until `budget` is spent.
pub fn run(target: fn(&[u8]), seeds: &[Vec<u8>], budget: Budget, seed: u64) -> Report {
    let mut rng = Rng::new(seed);
    let mut report = Report::default();
    let start = Instant::now();
    let mut i = 0u64;
    loop {
        let done = match budget {
            Budget::Inputs(n) => report.inputs >= n,
            Budget::Time(t) => start.elapsed() >= t,
        };
        if done {
            break;
        }
        let input = match seeds.get(i as usize) {
            Some(s) => s.clone(),
            None => mutate(&mut rng, seeds),
        };
        i += 1;
        if catch_unwind(AssertUnwindSafe(|| target(&input))).is_err() {
            report.panics += 1;
            report.first_panic.get_or_insert(input);
        }
        report.inputs += 1;
    }
    report.elapsed = start.elapsed();
    report
}

/// The seed corpus of a target, by name.
pub fn seeds_for(name: &str) -> Vec<Vec<u8>> {
    match name {
        "blob" => crate::seeds::blobs(),
        "link" => crate::seeds::link_scripts(),
        "parts" => crate::seeds::part_streams(),
        "checkpoint" => crate::seeds::checkpoints(),
        "trace" => crate::seeds::traces(),
        _ => Vec::new(),
    }
}
