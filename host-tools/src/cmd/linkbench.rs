//! `policy-tools linkbench`: the link budget per projector kind, and the share of decisions
//! made on a fresh observation when a ViT agent's bottleneck streams at camera rate through
//! the real firmware-bridge `Controller` over link-model's `Line` (baud rate, per-packet dice,
//! bursts), with and without the parts' Reed-Solomon parity (firmware-bridge `fec`).
//!
//! Seeded and deterministic: the same arguments print the same numbers. The time is
//! simulated (1 ms polls), so the figures do not depend on the machine.

use std::error::Error;

use clap::Args;
use firmware_bridge::host::LinkHost;
use firmware_bridge::wire::{
    LidarSummary, Odometry, LIDAR_NO_RETURN, LIDAR_SECTORS, MAX_BOTTLENECK_BYTES, MAX_CHUNK_BYTES,
    PARTS_CAPACITY,
};
use firmware_bridge::{Controller, Instant, Mode, ModelId, SupervisorConfig, Workspace};
use link_model::{FaultRates, LineSpec, Wire, BITS_PER_BYTE};
use policy_core::{Activation, AlignedBuf, AttentionScore, Config, Model, Projector};

#[derive(Args, Debug, Clone)]
pub struct LinkbenchArgs {
    /// Print the link budget table (bytes per decision per projector kind at 115200, 921600
    /// and 3 Mbaud) and exit.
    #[arg(long)]
    pub budget: bool,
    /// The observation: `cap_k4`, `pap_k8`, `lpr_d8`, `pca_c8` (bottlenecks), over `--vit`.
    #[arg(long, default_value = "pap_k8")]
    pub kind: String,
    /// The ViT: `s14`, `s14_reg`, `b14`, `b14_reg` (ViT-S/14 or ViT-B/14, 256 patch tokens;
    /// `_reg`: 261 tokens, with the CLS and 4 registers).
    #[arg(long, default_value = "s14_reg")]
    pub vit: String,
    /// Decisions to count (each run goes on until this many were due).
    #[arg(long, default_value_t = 1000, value_parser = super::at_least_one)]
    pub decisions: usize,
    /// Camera frames a second (each one observation).
    #[arg(long, default_value_t = 3.0)]
    pub camera_hz: f64,
    /// Data parts per observation (0: one per 2 KiB of bottleneck).
    #[arg(long, default_value_t = 0)]
    pub parts: u8,
    /// Parity parts per observation in the run with recovery (the other run has none).
    #[arg(long, default_value_t = 2)]
    pub parity: u8,
    /// Per-packet faults of the downlink (link-model's `--link-faults` spelling).
    #[arg(long, value_parser = FaultRates::parse, default_value = "drop=0.05")]
    pub link_faults: FaultRates,
    /// The line (link-model's `--link` spelling).
    #[arg(long, value_parser = LineSpec::parse, default_value = "baud=921600")]
    pub link: LineSpec,
    /// Seed of the link's dice and the observations' values: the same seed, the same figures.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// The ViTs of the budget: width and tokens.
const VITS: [(&str, usize, usize); 4] = [
    ("s14", 384, 256),
    ("s14_reg", 384, 261),
    ("b14", 768, 256),
    ("b14_reg", 768, 261),
];

/// The bottleneck kinds: the projector for a ViT of width `d` and `p` tokens.
fn projector(kind: &str) -> Option<Projector> {
    Some(match kind {
        "cap_k4" => Projector::CrossAttention {
            queries: 4,
            heads: 4,
        },
        "pap_k8" => Projector::PureAttention {
            queries: 8,
            score: AttentionScore::Dot,
        },
        "lpr_d8" => Projector::LinearPatchwise { dim: 8 },
        "pca_c8" => Projector::Pca { components: 8 },
        _ => return None,
    })
}

fn vit(name: &str) -> Option<(usize, usize)> {
    VITS.iter().find(|v| v.0 == name).map(|&(_, d, p)| (d, p))
}

/// A small agent over the ViT's output: what the bottleneck is, with a cheap policy behind it.
fn agent(projector: Projector, embed_dim: usize, tokens: usize) -> Config {
    Config {
        projector,
        tokens,
        embed_dim,
        visual_dim: 32,
        odom_dim: 8,
        num_actions: 28,
        action_embed_dim: 8,
        goal_dim: 8,
        hidden_size: 32,
        num_layers: 2,
        activation: Activation::Relu,
        has_value_head: false,
        reset_radius: 2.0,
    }
}

/// Data parts for a `len`-byte bottleneck: one per 2 KiB (a lost packet costs little, and a
/// part stays well under a bit error's reach), within the parts buffer with `m` parity.
fn default_parts(len: usize, m: usize) -> usize {
    let mut k = len.div_ceil(2048).max(1);
    while (k + m) * len.div_ceil(k) > PARTS_CAPACITY || len.div_ceil(k) > MAX_BOTTLENECK_BYTES {
        k += 1;
    }
    k
}

/// Framed bytes (with the leading delimiter) of what the host sends per decision besides the
/// observation: odometry and heartbeat at 30 Hz, the lidar summary at 10 Hz.
fn housekeeping_per_decision() -> Result<f64, Box<dyn Error>> {
    let mut host = LinkHost::new().with_leading_delimiter();
    let odo = host.odometry(Odometry::default())?.len();
    let hb = host.heartbeat(1_000_000)?.len();
    let lidar = host.lidar(clear())?.len();
    Ok(10.0 * (odo + hb) as f64 + 10.0 / 3.0 * lidar as f64)
}

fn clear() -> LidarSummary {
    LidarSummary {
        ranges_mm: [LIDAR_NO_RETURN; LIDAR_SECTORS],
    }
}

/// Framed bytes of one observation of `values` f32 in `k` + `m` parts (or one `Bottleneck`
/// packet when `k == 1`, `m == 0` and it fits).
fn observation_bytes(values: usize, k: u8, m: u8) -> Result<usize, Box<dyn Error>> {
    let mut host = LinkHost::new().with_leading_delimiter();
    let v = vec![0.5f32; values];
    if k == 1 && m == 0 && values * 4 <= MAX_BOTTLENECK_BYTES {
        return Ok(host.bottleneck(u32::MAX, &v)?.len());
    }
    Ok(host
        .bottleneck_parts(u32::MAX, &v, k, m)?
        .iter()
        .map(Vec::len)
        .sum())
}

/// The share of a 3 Hz decision's line time `bytes` take at `baud`.
fn share(bytes: f64, baud: f64) -> f64 {
    bytes * BITS_PER_BYTE as f64 * 3.0 / baud
}

/// The bottlenecks of the budget: what they are and their f32 values (`Config::bottleneck`:
/// CAP is K x D, PAP, LPR and PCA are K x P).
const BOTTLENECKS: [(&str, usize); 6] = [
    ("CAP K=4, ViT-S/14", 4 * 384),
    ("CAP K=4, ViT-B/14", 4 * 768),
    ("PAP K=4 / LPR D=4, 256 tokens", 4 * 256),
    ("PAP K=4 / LPR D=4, 261 tokens (registers)", 4 * 261),
    ("PAP K=8 / LPR D=8 / PCA C=8, 256 tokens", 8 * 256),
    (
        "PAP K=8 / LPR D=8 / PCA C=8, 261 tokens (registers)",
        8 * 261,
    ),
];

fn print_budget(parity: u8) -> Result<(), Box<dyn Error>> {
    let bauds = [115_200.0, 921_600.0, 3_000_000.0];
    let house = housekeeping_per_decision()?;
    println!(
        "link budget at 3 Hz, 8N1; framed bytes with the leading delimiter; every cell adds the \
         {house:.0} B a decision of odometry + heartbeat (30 Hz) and lidar summary (10 Hz); \
         share of the line at 115200 / 921600 / 3M baud, plain / with {parity} parity parts"
    );
    println!("| observation | payload B | sent B (parts) | with parity B (parts) | recovery overhead | 115200 | 921600 | 3M |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
    let pct = |bytes: f64, baud: f64| format!("{:.0} %", share(bytes + house, baud) * 100.0);
    // The lidar agent's scan: 72 beams of u16, three scans a decision (10 Hz).
    let mut host = LinkHost::new().with_leading_delimiter();
    let scan = host.scan(1, &[1000u16; 72])?.len() as f64;
    let row: Vec<String> = bauds.iter().map(|&b| pct(3.0 * scan, b)).collect();
    println!(
        "| lidar scan, 72 beams, x3 (10 Hz) | 144 | {} (1) | — | — | {} |",
        scan as usize,
        row.join(" | ")
    );
    for (name, values) in BOTTLENECKS {
        let len = values * 4;
        let k0 = len.div_ceil(MAX_BOTTLENECK_BYTES) as u8;
        let plain = observation_bytes(values, k0, 0)? as f64;
        let k = default_parts(len, usize::from(parity)) as u8;
        let coded = observation_bytes(values, k, parity)? as f64;
        let row: Vec<String> = bauds
            .iter()
            .map(|&b| format!("{} / {}", pct(plain, b), pct(coded, b)))
            .collect();
        println!(
            "| {name} | {len} | {} ({k0}) | {} ({k}+{parity}) | {:.0} % | {} |",
            plain as usize,
            coded as usize,
            100.0 * (coded - plain) / plain,
            row.join(" | ")
        );
    }
    for (name, d, p) in VITS {
        let features = vec![0u8; p * d * 2];
        let mut host = LinkHost::new().with_leading_delimiter();
        let per_chunk = MAX_CHUNK_BYTES / (2 * d);
        let packets = host.feature_packets(1, &features, d, per_chunk)?;
        let sent: usize = packets.iter().map(Vec::len).sum();
        let row: Vec<String> = bauds.iter().map(|&b| pct(sent as f64, b)).collect();
        println!(
            "| full features, {name} (f16) | {} | {sent} ({}) | — | — | {} |",
            p * d * 2,
            packets.len(),
            row.join(" | ")
        );
    }
    println!("(over 100 %: 3 Hz cannot be made at that baud rate)");
    Ok(())
}

/// What one run counted.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Tally {
    pub decisions: u64,
    pub fresh: u64,
    pub missed: u64,
    pub frames: u64,
    /// Camera frames the host did not send: the line's queue would have delivered them
    /// older than the controller's bound.
    pub skipped: u64,
    pub dropped: u64,
    pub recovered: u64,
    pub mean_age_ms: f64,
    pub line_share: f64,
}

/// Streams `config`'s bottleneck at `camera_hz` in `k` + `m` parts through `rates` over
/// `line` into a controller until `decisions` decisions were due.
#[allow(clippy::too_many_arguments)]
pub fn stream(
    config: &Config,
    (k, m): (u8, u8),
    camera_hz: f64,
    rates: FaultRates,
    line: LineSpec,
    decisions: u64,
    seed: u64,
) -> Result<Tally, Box<dyn Error>> {
    let blob = AlignedBuf::from_bytes(&seeded::random_blob(config, seed, &seeded::Init::DRIVING));
    let model = Model::from_bytes(blob.as_bytes()).map_err(|e| format!("{e:?}"))?;
    let req = model.requirements();
    let (mut scratch, mut hidden) = (vec![0f32; req.scratch_f32], vec![0f32; req.hidden_f32]);
    let mut ctl = Controller::new(&model, &mut hidden, SupervisorConfig::default())
        .map_err(|e| format!("{e:?}"))?;
    let max_age_us = ctl.decision_config().max_age.micros();
    let id = ModelId::of_model(&model);
    let mut host = LinkHost::new().with_leading_delimiter();
    let mut wire = Wire::with_line(rates, Some(line), seed ^ 0x6c62);
    let mut rng = seeded::Rng::new(seed ^ 0x6361);
    let values = config.bottleneck();
    let camera_us = (1e6 / camera_hz).round() as u64;
    let (mut episode, mut frame) = (1u32, 0u32);
    let mut t = Tally::default();
    let (mut age_sum, mut sent_bytes) = (0u64, 0u64);
    let mut cursor = 0;
    let mut now = 0u64;
    let mut counted = (0u64, 0u64);
    let mut next_frame = 17_000u64;
    while t.decisions < decisions {
        wire.clock_us(now);
        let mut send = |wire: &mut Wire, packet: Vec<u8>| {
            sent_bytes += packet.len() as u64;
            wire.send(&packet);
        };
        let running = ctl.mode() == Mode::Running && ctl.status().episode == episode;
        if ctl.mode() == Mode::Stopped {
            // The policy chose stop: the next episode.
            episode += 1;
        }
        if now.is_multiple_of(250_000) && !running {
            // Resent until the controller runs the episode (idempotent on its side).
            send(&mut wire, host.hello(1, id)?);
            send(&mut wire, host.goal(episode, 5.0, 0.3)?);
        }
        if now.is_multiple_of(33_000) {
            send(&mut wire, host.odometry(Odometry::default())?);
            send(&mut wire, host.heartbeat((now / 1000) as u32)?);
        }
        if now.is_multiple_of(100_000) {
            send(&mut wire, host.lidar(clear())?);
        }
        if now >= next_frame {
            // The camera's own clock, 17 ms off the decision schedule's phase.
            next_frame += camera_us;
            frame += 1;
            t.frames += 1;
            let v: Vec<f32> = (0..values).map(|_| rng.symmetric(2.0)).collect();
            let packets = host.bottleneck_parts(frame, &v, k, m)?;
            let bytes: usize = packets.iter().map(Vec::len).sum();
            // The host's one judgement: a frame the queue would deliver stale is not sent.
            if wire.arrival_us(bytes) - now > max_age_us {
                t.skipped += 1;
            } else {
                for p in packets {
                    send(&mut wire, p);
                }
            }
        }
        let at = Instant::from_micros(now);
        loop {
            let mut ws = Workspace::new(&mut scratch);
            let p = ctl.poll_and_decide(&mut ws, &wire.bytes[cursor..], at);
            cursor += p.consumed;
            if let Some(d) = p.decided.filter(|_| p.stepped.is_some()) {
                age_sum += d.age.micros();
            }
            if cursor == wire.bytes.len() || (p.consumed == 0 && !ws.is_spent()) {
                break;
            }
        }
        wire.bytes.drain(..cursor);
        cursor = 0;
        while ctl.take_fault().is_some() {}
        let c = ctl.counters();
        let (stepped, missed) = (u64::from(c.frames_stepped), u64::from(c.decisions_missed));
        t.decisions += (stepped - counted.0) + (missed - counted.1);
        t.fresh += stepped - counted.0;
        t.missed += missed - counted.1;
        counted = (stepped, missed);
        t.dropped = u64::from(c.frames_dropped);
        t.recovered = u64::from(c.observations_recovered);
        now += 1000;
    }
    t.mean_age_ms = age_sum as f64 / t.fresh.max(1) as f64 / 1000.0;
    t.line_share = match line.baud {
        Some(b) => sent_bytes as f64 * BITS_PER_BYTE as f64 / (now as f64 / 1e6) / f64::from(b),
        None => 0.0,
    };
    Ok(t)
}

pub fn run(args: &LinkbenchArgs) -> Result<(), Box<dyn Error>> {
    if args.parity > 4 {
        return Err("--parity: at most 4".into());
    }
    if args.budget {
        return print_budget(args.parity);
    }
    let proj = projector(&args.kind).ok_or_else(|| {
        format!(
            "--kind {}: cap_k4, pap_k8, lpr_d8 or pca_c8 (full features cannot make 3 Hz on a \
             UART: see --budget)",
            args.kind
        )
    })?;
    let (d, p) =
        vit(&args.vit).ok_or_else(|| format!("--vit {}: s14, s14_reg, b14, b14_reg", args.vit))?;
    if !(args.camera_hz > 0.0 && args.camera_hz <= 100.0) {
        return Err("--camera-hz: in (0, 100]".into());
    }
    let config = agent(proj, d, p);
    let len = config.bottleneck() * 4;
    let k = match args.parts {
        0 => default_parts(len, usize::from(args.parity)) as u8,
        k => k,
    };
    println!(
        "{} over {} ({len} B), camera {} Hz, {k} data parts, link {:?}, faults {:?}, seed {}",
        args.kind, args.vit, args.camera_hz, args.link, args.link_faults, args.seed
    );
    println!("| parity | decisions | fresh | missed | fresh % | frames | skipped | dropped | recovered | mean age ms | line share |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for m in [0, args.parity] {
        let t = stream(
            &config,
            (k, m),
            args.camera_hz,
            args.link_faults,
            args.link,
            args.decisions as u64,
            args.seed,
        )?;
        println!(
            "| {k}+{m} | {} | {} | {} | {:.2} % | {} | {} | {} | {} | {:.0} | {:.0} % |",
            t.decisions,
            t.fresh,
            t.missed,
            100.0 * t.fresh as f64 / t.decisions.max(1) as f64,
            t.frames,
            t.skipped,
            t.dropped,
            t.recovered,
            t.mean_age_ms,
            100.0 * t.line_share
        );
        if args.parity == 0 {
            break;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The same seed gives the same tally, parity restores what a lossy line takes, and a
    /// clean line makes every decision fresh.
    #[test]
    fn parity_turns_lost_parts_into_fresh_decisions_deterministically() {
        let config = agent(projector("pap_k8").unwrap(), 384, 261);
        let line = LineSpec::parse("baud=921600").unwrap();
        let lossy = FaultRates::parse("drop=0.1").unwrap();
        let run = |m, rates| stream(&config, (5, m), 3.0, rates, line, 120, 7).unwrap();
        let (plain, coded) = (run(0, lossy), run(2, lossy));
        assert_eq!(plain, run(0, lossy));
        assert!(plain.decisions >= 120 && coded.decisions >= 120);
        assert!(coded.fresh > plain.fresh, "{plain:?} {coded:?}");
        assert!(coded.recovered > 0 && plain.recovered == 0);
        let clean = run(2, FaultRates::default());
        // The first decision waits for the goal; every later one is fresh.
        assert!(clean.missed <= 1, "{clean:?}");
    }
}
