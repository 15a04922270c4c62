//! `policy-tools drive`: the host process of a robot, here on navsim's plant (`--sim`): the
//! lidar agent's scans, odometry, lidar summary and heartbeat go down the link, the uplinks
//! (commands, statuses, faults) come back counted, a status line runs, and a per-stage latency
//! table closes the run. In-process (the controller in this process, as `sim --blob` runs it)
//! or, with `--board`, the controller firmware under QEMU in the loop (hil's `pil`): the plant
//! then moves by the firmware's wheel output. Either way the JSON is `sim`'s, episode for
//! episode, and `--compare` lists two such reports side by side.

use std::cell::RefCell;
use std::error::Error;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use clap::{Args, ValueEnum};
use hil::pil::{run_episode, run_episode_emulated, Live, PilConfig, PilEpisode};
use hil::{Board, Transport};
use policy_core::Model;
use recording::{Recorder, Session};
use serde_json::Value;
use sim::config::PHYSICS_HZ;
use sim::deployed::{Deployment, FeatureSource, Stages, Synthetic};
use sim::observer::{Observer, Unobserved};
use sim::run::{run_episodes_with, Report, RunConfig};
use sim::stages::percentiles;

use super::sim::{load_config, load_worlds, print_table, WorldArgs};
use super::{drive_pipeline, drive_vit};

/// How `--board` reaches the firmware.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum DriveLink {
    /// The lockstep FIFOs, QEMU under `-icount shift=0,sleep=off`, the host answering in the
    /// firmware's time: deterministic, the same episodes on any machine.
    Lockstep,
    /// UART0 as QEMU's pseudo-terminal, opened through the serial-port code a board's
    /// /dev/ttyACM0 takes; the plant on the host's clock (real time, the machine's load in it).
    Serial,
}

#[derive(Args, Debug)]
pub struct DriveArgs {
    /// Observations from navsim's plant: its lidar (a lidar agent's blob) or, with
    /// --encoder, its rendered RGB view.
    #[arg(long, conflicts_with = "images")]
    pub sim: bool,
    /// Observations from a directory of frames (PNG or JPEG, in name order) played at the
    /// agent's 3 Hz, no plant (odometry zero): needs --encoder.
    #[arg(long)]
    pub images: Option<PathBuf>,
    /// With --images: the goal sent at the start, `R,PHI` (metres, radians; polar from the
    /// start pose).
    #[arg(long, default_value = "5,0", requires = "images")]
    pub goal: String,
    /// The blob (`policy-tools quantize`): a lidar agent's, or with --encoder a visual one.
    #[arg(long, required_unless_present = "paper")]
    pub blob: Option<PathBuf>,
    #[command(flatten)]
    pub vit: super::drive_vit::VitArgs,
    #[command(flatten)]
    pub world: WorldArgs,
    /// Per-episode results and aggregates, as `sim --json` writes them.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Run the controller firmware for this board under QEMU in the loop.
    #[arg(long, value_enum)]
    pub board: Option<Board>,
    /// With --board: the link to the firmware.
    #[arg(long, value_enum, default_value = "lockstep")]
    pub link: DriveLink,
    /// With --board --link serial: the rate the host sets on the pty.
    #[arg(long, default_value_t = hil::SERIAL_BAUD)]
    pub baud: u32,
    /// The firmware ELF (default: firmware/target/<triple>/release/navpolicy-firmware).
    #[arg(long)]
    pub firmware: Option<PathBuf>,
    /// The QEMU binary.
    #[arg(long, default_value = "qemu-system-arm")]
    pub qemu: PathBuf,
    /// Seconds of the host's time to wait for the firmware before giving up.
    #[arg(long, default_value_t = 60)]
    pub stall_timeout: u64,
    /// Another run's JSON (`sim --json`, `drive --json`): list the episodes side by side.
    #[arg(long)]
    pub compare: Option<PathBuf>,
    /// Without --board: the controller in-process at the firmware's rounds (1 kHz, the
    /// lockstep line, the step handed back as on the M7) instead of polled at the 30 Hz ticks.
    #[arg(long, conflicts_with = "board")]
    pub rounds: bool,
    /// Record the session to this MCAP file (written under FILE.partial, renamed at the end).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Tests: act as if Ctrl-C came once an episode's plant reaches this tick (30 Hz).
    #[arg(long, hide = true)]
    pub stop_after_ticks: Option<u64>,
}

/// The 333 ms decision period every stage is held against.
const BUDGET_MS: f64 = 1000.0 / 3.0;

pub fn run(a: &DriveArgs) -> Result<(), Box<dyn Error>> {
    if let Some(dir) = a.images.as_deref() {
        return super::drive_images::run(a, dir);
    }
    if !a.sim {
        return Err(
            "drive needs an observation source: --sim (navsim's plant) or --images DIR".into(),
        );
    }
    let config = load_config(a.world.config.as_deref())?;
    let mut camera = a.vit.encoder()?;
    if camera.is_some() && a.board.is_some() {
        return Err(
            "--encoder runs the controller in-process (--board takes a lidar agent)".into(),
        );
    }
    let (blob, blob_path) =
        drive_vit::load_blob(a.blob.as_deref(), a.vit.paper.as_deref(), camera.as_ref())?;
    let model =
        Model::from_bytes(blob.as_bytes()).map_err(|e| format!("{}: {e}", blob_path.display()))?;
    drive_vit::check_blob(&model, camera.as_ref())
        .map_err(|e| format!("{}: {e}", blob_path.display()))?;
    let firmware = a
        .board
        .map(|b| a.firmware.clone().unwrap_or_else(|| b.default_firmware()));
    if let Some(f) = firmware.as_ref().filter(|f| !f.is_file()) {
        return Err(format!(
            "no firmware at {} (build it with scripts/test.sh, or pass --firmware)",
            f.display()
        )
        .into());
    }
    let other = a.compare.as_deref().map(read_report).transpose()?;
    let worlds = load_worlds(&a.world, &config)?;
    let source = match a.board {
        Some(b) => format!("drive (firmware on {} over {:?})", b.machine(), a.link),
        None => "drive (in-process controller)".to_string(),
    };
    // The RGB path's host split, for the table (None: the lidar agent).
    let rgb = camera.as_ref().map(|c| c.host_bottleneck());
    // Paced to the wall clock, the ViT runs on its own thread and the plant ticks on.
    let mut pipelined = match camera.take() {
        Some(c) if a.vit.real_time && !a.vit.vit_on_loop_thread => {
            Some(drive_pipeline::Pipelined::spawn(c))
        }
        c => {
            camera = c;
            None
        }
    };
    let source = match rgb {
        Some(c) => format!(
            "{source}, RGB through {}, {}",
            a.vit.label(),
            if c {
                "the projector's bottleneck on the host"
            } else {
                "features over the link"
            }
        ),
        None => source,
    };
    let session = Session::of(&source, &blob_path, &model, a.world.seed, a.world.episodes);
    let recorder = RefCell::new(
        a.record
            .as_deref()
            .map(|p| Recorder::create(p, &session))
            .transpose()?,
    );
    let rc = RunConfig::new(
        config,
        sim::run::AgentKind::Policy,
        a.world.episodes,
        a.world.seed,
    );

    // Ctrl-C: the host sends the episode's Stop (schema 7) and waits up to 200 ms (the
    // controller's time) for a status showing it stopped, then the session closes; the report
    // holds the episodes finished, and drive exits 2.
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed))
        .map_err(|e| format!("Ctrl-C handler: {e}"))?;

    let bar = indicatif::ProgressBar::new(a.world.episodes as u64);
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "{bar:30} {pos}/{len} episodes [{elapsed_precise}] {msg}",
    ) {
        bar.set_style(style);
    }
    let mut stages = Stages::default();
    let mut deadlines = drive_vit::Deadlines::default();
    let mut undecodable = 0u64;
    let (mut successes, mut done, mut sim_seconds) = (0usize, 0usize, 0.0f64);
    let mut firmware_ms = 0u64;
    let started = Instant::now();
    let mut interrupted = false;
    // Interrupted: the ms from the Stop to the status showing it (None: not within the wait).
    let mut stop_confirmed = None;
    let report = {
        let stop_after = |tick: u64| {
            if a.stop_after_ticks.is_some_and(|n| tick >= n) {
                stop.store(true, Ordering::Relaxed);
            }
        };
        let mut episode = |i: usize, plant: &mut sim::plant::Plant<'_>| {
            if stop.load(Ordering::Relaxed) {
                return Err(interrupt(&mut interrupted, &mut stop_confirmed, None));
            }
            let max_steps = rc.sim.episode.max_steps;
            let mut rec = recorder.borrow_mut();
            let mut unobserved = Unobserved;
            let observer: &mut dyn Observer = match rec.as_mut() {
                Some(r) => r,
                None => &mut unobserved,
            };
            observer.episode(i, plant);
            match (a.board, firmware.as_deref()) {
                (Some(board), Some(fw)) => {
                    let cfg = PilConfig {
                        qemu: &a.qemu,
                        board,
                        firmware: fw,
                        link: match a.link {
                            DriveLink::Lockstep => Transport::Lockstep,
                            DriveLink::Serial => Transport::Serial,
                        },
                        baud: a.baud,
                        blob: blob.as_bytes(),
                        zones: rc.supervisor.zones,
                        stall_timeout: Duration::from_secs(a.stall_timeout),
                    };
                    let hz = u64::from(PHYSICS_HZ);
                    let mut live = |l: &Live| {
                        if let Some(r) = rec.as_mut() {
                            r.record_wheels((l.tick - 1) * 1_000_000 / hz, l.v, l.w, l.faults);
                        }
                        stop_after(l.tick);
                        if l.tick.is_multiple_of(hz) {
                            bar.set_message(format!(
                                "ep {i}: {:.0} s sim, {:.1} s firmware, {} decisions, v {:.2} w {:.2}, faults {:#06x}",
                                l.tick as f64 / hz as f64,
                                f64::from(l.firmware_ms) / 1e3,
                                l.decisions,
                                l.v,
                                l.w,
                                l.faults,
                            ));
                        }
                    };
                    let e = run_episode(&cfg, &model, plant, max_steps, &stop, &mut live)
                        .map_err(|e| lost_mid_episode(i, plant.ticks(), e))?;
                    if let Some(r) = rec.as_mut() {
                        record_pil(r, &e);
                    }
                    merge(&mut stages, &e.stages);
                    undecodable += e.undecodable;
                    firmware_ms += u64::from(e.firmware_ms);
                    if e.interrupted {
                        let at = e.stop_confirmed;
                        return Err(interrupt(&mut interrupted, &mut stop_confirmed, at));
                    }
                    Ok(e.ending)
                }
                _ if a.rounds => {
                    let zones = rc.supervisor.zones;
                    let e =
                        run_episode_emulated(&model, zones, plant, max_steps, &stop, &mut |l| {
                            stop_after(l.tick)
                        })?;
                    if let Some(r) = rec.as_mut() {
                        record_pil(r, &e);
                    }
                    merge(&mut stages, &e.stages);
                    if e.interrupted {
                        let at = e.stop_confirmed;
                        return Err(interrupt(&mut interrupted, &mut stop_confirmed, at));
                    }
                    Ok(e.ending)
                }
                _ => {
                    let seed = rc.seed ^ i as u64;
                    let d = Deployment {
                        model: &model,
                        supervisor: rc.supervisor,
                        max_steps,
                        faults: rc.link_faults,
                        line: rc.line,
                        seed,
                    };
                    let mut synthetic = Synthetic {
                        model: &model,
                        seed,
                    };
                    let source: &mut dyn FeatureSource = match (camera.as_mut(), pipelined.as_mut())
                    {
                        (Some(c), _) => c,
                        (None, Some(p)) => p,
                        (None, None) => &mut synthetic,
                    };
                    let mut pacer;
                    let observer: &mut dyn Observer = if a.vit.real_time {
                        pacer = drive_vit::Pacer::new(observer, &mut deadlines);
                        &mut pacer
                    } else {
                        observer
                    };
                    let stopping = |tick| {
                        stop_after(tick);
                        stop.load(Ordering::Relaxed)
                    };
                    let mut ep = Stages::default();
                    let e = d.run_with(plant, source, &mut ep, observer, &stopping)?;
                    observer.stages(&ep);
                    merge(&mut stages, &ep);
                    if let Some(i) = e.interrupted {
                        let at = i.confirmed_ms;
                        return Err(interrupt(&mut interrupted, &mut stop_confirmed, at));
                    }
                    Ok(e.ending)
                }
            }
        };
        run_episodes_with(&worlds, &rc, &mut episode, |ep| {
            if let Some(r) = recorder.borrow_mut().as_mut() {
                r.finished(ep.result);
            }
            done += 1;
            successes += usize::from(ep.result.success);
            sim_seconds += ep.result.time;
            bar.inc(1);
            bar.set_message(format!(
                "SR {:.2}, {:.2}x real time",
                successes as f64 / done as f64,
                sim_seconds / started.elapsed().as_secs_f64().max(1e-9)
            ));
        })
    };
    let wall = started.elapsed().as_secs_f64();
    bar.finish_and_clear();
    // Interrupted, the recording is closed with what it holds (a complete file); on an error
    // it is dropped, and its partial file with it.
    match (&report, recorder.into_inner()) {
        (Err(_), r) if !interrupted => drop(r),
        (_, Some(r)) => eprintln!("recording: {}", r.finish()?.display()),
        (_, None) => {}
    };
    let report = match report {
        Ok(r) => r,
        Err(e) if interrupted => {
            match stop_confirmed {
                Some(ms) => eprintln!("{e}: Stop sent, the controller reported it stopped {ms} ms later; session closed"),
                None => eprintln!(
                    "{e}: Stop sent, no status showed it within {} ms; the controller's watchdog stops the wheels; session closed",
                    hil::pil::STOP_WAIT_MS
                ),
            }
            eprintln!("{done} episodes finished, no JSON written");
            print_stages(
                &stages,
                undecodable,
                a.board.is_some(),
                rgb,
                "capture (the camera frame rendered)",
            );
            return Err(e);
        }
        Err(e) => {
            eprintln!("{done} episodes finished, no JSON written");
            return Err(e);
        }
    };
    if let Some(path) = &a.json {
        std::fs::write(path, report.to_json()).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    let steps = report.episodes.iter().map(|e| u64::from(e.steps)).sum();
    print_table(&report, wall, steps);
    let on = match a.board {
        Some(b) => format!("firmware on {} over {:?}", b.machine(), a.link).to_lowercase(),
        None => "in-process controller".to_string(),
    };
    println!(
        "{on}: {sim_seconds:.1} s simulated in {wall:.1} s: {:.2}x real time{}",
        sim_seconds / wall.max(1e-9),
        if firmware_ms > 0 {
            format!(
                " ({:.1} s of the firmware's time)",
                firmware_ms as f64 / 1e3
            )
        } else {
            String::new()
        }
    );
    print_stages(
        &stages,
        undecodable,
        a.board.is_some(),
        rgb,
        "capture (the camera frame rendered)",
    );
    if let Some(p) = pipelined.take() {
        println!(
            "the ViT on its own thread: {} frames not captured while it was busy",
            p.dropped
        );
        camera = p.finish();
    }
    if let Some(c) = camera.as_ref() {
        drive_vit::print_vit_cpu(c);
    }
    if a.vit.real_time {
        drive_vit::print_deadlines(&deadlines);
    }
    if let Some(other) = other {
        print_compare(
            &report,
            &other,
            a.compare.as_deref().unwrap_or(Path::new("")),
        );
    }
    Ok(())
}

/// The episode loop's error for an interrupted run, noting it and the Stop's confirmation
/// (`confirmed`: the ms from the Stop to the status showing it; `None`: not within the wait).
fn interrupt(
    interrupted: &mut bool,
    stop_confirmed: &mut Option<u32>,
    confirmed: Option<u32>,
) -> Box<dyn Error> {
    *interrupted = true;
    *stop_confirmed = confirmed;
    "interrupted (Ctrl-C)".into()
}

/// The firmware's link failed mid-episode (the device gone, QEMU killed, no status for
/// `--stall-timeout`): drive exits 2 with where it was, rather than reopening the port. A new
/// session is a fresh controller (hidden state, decision clock, supervisor), so the episode
/// could not go on, and one restarted or dropped would bias the run's SR; the report is
/// `sim`'s, all the episodes or none. A robot's service manager restarts `drive`.
fn lost_mid_episode(i: usize, tick: u64, e: hil::RunError) -> Box<dyn Error> {
    format!(
        "episode {i}, {:.1} s in (tick {tick}): {e}\n\
         the episode is not resumed (a new session is a fresh controller); a board's controller \
         stops the wheels by its watchdog once its inputs go stale",
        tick as f64 / f64::from(sim::config::PHYSICS_HZ),
    )
    .into()
}

/// A PIL (or `--rounds`) episode's goal, decisions and stages into the recording: the
/// firmware's Command uplink names the frame and action, and the host knows what it sent.
fn record_pil(r: &mut Recorder, e: &PilEpisode) {
    r.record_goal(e.goal.0, e.goal.1);
    for (k, d) in e.decisions.iter().enumerate() {
        let t_us = u64::from(d.t_ms) * 1000;
        r.record_firmware_decision(t_us, k, d.frame, d.action, d.odometry.as_ref(), &d.scan_mm);
    }
    r.record_stages(&e.stages);
}

fn merge(into: &mut Stages, from: &Stages) {
    into.capture.extend(&from.capture);
    into.camera.extend(&from.camera);
    into.preprocess.extend(&from.preprocess);
    into.vit.extend(&from.vit);
    into.bottleneck.extend(&from.bottleneck);
    into.link_send.extend(&from.link_send);
    into.round_trip.extend(&from.round_trip);
    into.commands += from.commands;
    into.statuses += from.statuses;
    into.faults += from.faults;
}

pub(crate) fn print_stages(
    s: &Stages,
    undecodable: u64,
    board: bool,
    rgb: Option<bool>,
    camera_capture: &str,
) {
    println!(
        "uplinks: {} commands, {} statuses, {} faults{}",
        s.commands,
        s.statuses,
        s.faults,
        if board {
            format!(", {undecodable} that did not decode")
        } else {
            " (in-process: commands are the decisions)".to_string()
        }
    );
    println!("| stage (host wall clock) | n | p50 ms | p99 ms | max ms | max / 333 ms budget |");
    println!("| --- | --- | --- | --- | --- | --- |");
    let camera = rgb;
    let round_trip = match (board, camera.is_some()) {
        (true, _) => {
            "decision round trip (scan sent -> its Command uplink, QEMU's emulation included)"
        }
        (false, false) => "decision round trip (scan sent -> the controller's decision on it)",
        (false, true) => {
            "decision round trip (frame sent -> the controller's decision on it: the GRU, heads)"
        }
    };
    let host_bottleneck = camera == Some(true);
    let mut rows = vec![("capture (odometry, lidar scan; every tick)", &s.capture)];
    if camera.is_some() {
        rows.retain(|(_, d)| !d.is_empty());
        rows.extend([
            (camera_capture, &s.camera),
            ("preprocess (resize, normalise)", &s.preprocess),
            ("ViT (candle, f32, the frame's forward pass)", &s.vit),
        ]);
        if host_bottleneck {
            rows.push(("bottleneck (the projector on the host)", &s.bottleneck));
        }
    } else {
        rows.push(("preprocess (scan to the blob's beams, mm)", &s.preprocess));
    }
    rows.extend([
        ("link send (framing, the write)", &s.link_send),
        (round_trip, &s.round_trip),
    ]);
    for (name, d) in rows {
        match percentiles(d) {
            Some((p50, p99, max)) => println!(
                "| {name} | {} | {p50:.3} | {p99:.3} | {max:.3} | {:.1}% |",
                d.len(),
                100.0 * max / BUDGET_MS
            ),
            None => println!("| {name} | 0 | - | - | - | - |"),
        }
    }
    if camera.is_none() {
        println!(
            "| bottleneck | - | - | - | - | none on the host: the lidar agent's projector runs on the controller |"
        );
    } else if !host_bottleneck {
        println!(
            "| bottleneck | - | - | - | - | none on the host (--features-on-link): the controller runs the projector |"
        );
    }
}

fn read_report(path: &Path) -> Result<Value, Box<dyn Error>> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let v: Value =
        serde_json::from_str(&text).map_err(|e| format!("--compare {}: {e}", path.display()))?;
    if !v["episodes"].is_array() {
        return Err(format!(
            "--compare {}: not a sim/drive report (no episodes)",
            path.display()
        )
        .into());
    }
    Ok(v)
}

/// This run's episodes against `other`'s, by index: outcome, steps, final distance.
fn print_compare(this: &Report, other: &Value, path: &Path) {
    let others = other["episodes"].as_array().cloned().unwrap_or_default();
    println!(
        "| episode | map | this: success, steps, final m | {}: success, steps, final m | |",
        path.display()
    );
    println!("| --- | --- | --- | --- | --- |");
    let (mut same, mut both) = (0usize, 0usize);
    let mut other_successes = 0usize;
    for e in &this.episodes {
        let Some(o) = others.iter().find(|o| o["index"] == e.index) else {
            continue;
        };
        both += 1;
        let os = o["success"].as_bool().unwrap_or(false);
        other_successes += usize::from(os);
        same += usize::from(os == e.success);
        println!(
            "| {} | {} | {}, {}, {:.3} | {}, {}, {:.3} | {} |",
            e.index,
            e.map,
            e.success,
            e.steps,
            e.final_distance,
            os,
            o["steps"],
            o["final_distance"].as_f64().unwrap_or(f64::NAN),
            if os == e.success { "" } else { "differs" }
        );
    }
    let sr = this.episodes.iter().filter(|e| e.success).count() as f64
        / this.episodes.len().max(1) as f64;
    println!(
        "{both} episodes in both: {same} with the same outcome; SR this {sr:.3}, other {:.3} on them ({:+.1} points)",
        other_successes as f64 / both.max(1) as f64,
        100.0 * (sr - other_successes as f64 / both.max(1) as f64)
    );
}
