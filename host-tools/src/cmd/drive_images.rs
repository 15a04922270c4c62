//! `drive --images DIR`: a directory of camera frames as the observation source, played at
//! the agent's 3 Hz (frame k captured at k x 333 ms of the controller's clock), with no plant
//! behind it: the odometry sent is zero (no sidecar is read), the lidar summary is a clear
//! one (every sector at the lidar's range: a frame set has no lidar, and the supervisor's
//! zones must not stop a robot that is not there). Each frame goes through the ViT as
//! `extract` decodes and preprocesses it, the projector's bottleneck is computed on the host
//! (or the features sent, `--features-on-link`), and the controller in this process decides
//! on it. The decisions are printed and, with `--json`, written (by rename, at the end: a
//! frame that does not decode ends the run with nothing written).

use std::error::Error;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use firmware_bridge::host::LinkHost;
use firmware_bridge::wire::{LidarSummary, LIDAR_SECTORS};
use firmware_bridge::{Controller, ModelId, SupervisorConfig, Workspace};
use policy_core::{Features, Model};
use serde_json::json;
use sim::config::{PHYSICS_HZ, TICKS_PER_STEP};
use sim::deployed::FeatureSource;
use sim::stages::Stages;
use sim_camera::ViewEncoder;

use super::drive::{print_stages, DriveArgs};
use super::drive_vit::{self, Deadlines, PERIOD};

/// Physics-rate ticks (30 Hz) per frame (3 Hz), and the rate.
const TICKS_PER_FRAME: u64 = TICKS_PER_STEP as u64;
const HZ: u64 = PHYSICS_HZ as u64;

/// The frames of `dir`: its PNG and JPEG files in name order. A missing directory, a file in
/// its place, or one without frames is a named error.
pub fn list_frames(dir: &Path) -> Result<Vec<PathBuf>, String> {
    let entries = std::fs::read_dir(dir).map_err(|e| {
        if dir.exists() && !dir.is_dir() {
            format!("--images {}: not a directory", dir.display())
        } else {
            format!("--images {}: {e}", dir.display())
        }
    })?;
    let mut frames: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .and_then(|x| x.to_str())
                .is_some_and(|x| matches!(x.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
        })
        .collect();
    frames.sort();
    if frames.is_empty() {
        return Err(format!(
            "--images {}: no frames (no .png, .jpg or .jpeg files in it)",
            dir.display()
        ));
    }
    Ok(frames)
}

fn parse_goal(text: &str) -> Result<(f32, f32), String> {
    let bad = || format!("--goal {text}: expected R,PHI (metres, radians), e.g. 5,0");
    let (r, phi) = text.split_once(',').ok_or_else(bad)?;
    let r: f32 = r.trim().parse().map_err(|_| bad())?;
    let phi: f32 = phi.trim().parse().map_err(|_| bad())?;
    if !(r.is_finite() && phi.is_finite() && r >= 0.0) {
        return Err(bad());
    }
    Ok((r, phi))
}

/// One decision the controller took on a frame.
struct Decided {
    frame: u32,
    action: usize,
    logits: Vec<f32>,
    v: f32,
    w: f32,
}

pub fn run(a: &DriveArgs, dir: &Path) -> Result<(), Box<dyn Error>> {
    if a.board.is_some() || a.rounds || a.record.is_some() || a.compare.is_some() {
        return Err(
            "--images runs the controller in-process; --board, --rounds, --record and \
             --compare take --sim"
                .into(),
        );
    }
    let frames = list_frames(dir)?;
    let (r, phi) = parse_goal(&a.goal)?;
    let mut camera = a
        .vit
        .encoder()?
        .ok_or("--images needs its ViT: --encoder NAME (--weights FILE or --random-vit)")?;
    let (blob, blob_path) =
        drive_vit::load_blob(a.blob.as_deref(), a.vit.paper.as_deref(), Some(&camera))?;
    let model =
        Model::from_bytes(blob.as_bytes()).map_err(|e| format!("{}: {e}", blob_path.display()))?;
    drive_vit::check_blob(&model, Some(&camera))
        .map_err(|e| format!("{}: {e}", blob_path.display()))?;
    let mut stages = Stages::default();
    let mut deadlines = Deadlines::default();
    let decided = drive(
        &model,
        &mut camera,
        &frames,
        (r, phi),
        a.vit.real_time,
        &mut stages,
        &mut deadlines,
    )?;
    for d in &decided {
        let name = frames
            .get(d.frame as usize)
            .map_or(String::new(), |p| name_of(p));
        println!(
            "frame {} ({name}): action {} (the wheels' command then: v {:.2} m/s, w {:.2} rad/s)",
            d.frame, d.action, d.v, d.w
        );
    }
    println!(
        "{} frames from {}, {} decisions",
        frames.len(),
        dir.display(),
        decided.len()
    );
    print_stages(
        &stages,
        0,
        false,
        Some(camera.host_bottleneck()),
        "capture (the frame's file read and decoded)",
    );
    drive_vit::print_vit_cpu(&camera);
    if a.vit.real_time {
        drive_vit::print_deadlines(&deadlines);
    }
    if let Some(path) = &a.json {
        let report = json!({
            "source": "drive --images",
            "images": dir.display().to_string(),
            "blob": blob_path.display().to_string(),
            "model_id": ModelId::of_model(&model).to_string(),
            "goal": [r, phi],
            "odometry": "zero (no sidecar)",
            "host_bottleneck": camera.host_bottleneck(),
            "frames": frames.iter().map(|p| name_of(p)).collect::<Vec<_>>(),
            "decisions": decided.iter().map(|d| json!({
                "frame": d.frame,
                "image": frames.get(d.frame as usize).map(|p| name_of(p)),
                "action": d.action,
                "logits": d.logits,
                "command_v": d.v,
                "command_w": d.w,
            })).collect::<Vec<_>>(),
        });
        let partial = path.with_extension("json.partial");
        std::fs::write(&partial, serde_json::to_string_pretty(&report)?)
            .and_then(|()| std::fs::rename(&partial, path))
            .map_err(|e| {
                let _ = std::fs::remove_file(&partial);
                format!("{}: {e}", path.display())
            })?;
    }
    Ok(())
}

fn name_of(p: &Path) -> String {
    p.file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
}

/// The session, the goal, then frame k at tick 10 k (odometry, heartbeat and the clear lidar
/// summary every tick), the controller polled every tick until the last frame's decision.
fn drive(
    model: &Model<'_>,
    camera: &mut ViewEncoder,
    frames: &[PathBuf],
    (r, phi): (f32, f32),
    real_time: bool,
    stages: &mut Stages,
    deadlines: &mut Deadlines,
) -> Result<Vec<Decided>, Box<dyn Error>> {
    let req = model.requirements();
    let mut scratch = vec![0f32; req.scratch_f32];
    let mut hidden = vec![0f32; req.hidden_f32];
    let mut bn_scratch = vec![0f32; req.scratch_f32];
    let mut ctl = Controller::new(model, &mut hidden, SupervisorConfig::default())
        .map_err(|e| format!("the controller refused the blob: {e:?}"))?;
    let mut host = LinkHost::new();
    let clear = LidarSummary {
        ranges_mm: [u16::MAX; LIDAR_SECTORS],
    };
    let embed = model.config().embed_dim;
    let mut decided = Vec::new();
    let mut faults = Vec::new();
    let mut sent_at: Vec<Instant> = Vec::new();
    // When each frame's capture began (its tick's start): the deadline is 333 ms later.
    let mut captured_at: Vec<Instant> = Vec::new();
    // The last frame's decision window (100 ms, three ticks), not the next decision's: with
    // no frame after the last, that one would only be missed.
    let last_tick = (frames.len() as u64 - 1) * TICKS_PER_FRAME + 3;
    let start = Instant::now();
    for tick in 0..last_tick {
        let now_us = tick * 1_000_000 / HZ;
        let now = firmware_bridge::Instant::from_micros(now_us);
        let mut input = Vec::new();
        if tick == 0 {
            input.extend(host.hello(1, ModelId::of_model(model))?);
            input.extend(host.goal(1, r, phi)?);
        }
        input.extend(host.odometry([0.0f32; 5])?);
        input.extend(host.heartbeat((now_us / 1000) as u32)?);
        if tick % 3 == 0 {
            input.extend(host.lidar(clear)?);
        }
        let k = (tick / TICKS_PER_FRAME) as usize;
        let tick_began = Instant::now();
        if tick % TICKS_PER_FRAME == 0 && k < frames.len() {
            let path = &frames[k];
            captured_at.push(tick_began);
            let t0 = Instant::now();
            let img = image::ImageReader::open(path)
                .map_err(|e| e.to_string())
                .and_then(|r| r.with_guessed_format().map_err(|e| e.to_string()))
                .and_then(|r| r.decode().map_err(|e| e.to_string()))
                .map_err(|e| {
                    format!(
                        "--images: frame {k} ({}) does not decode: {e}",
                        path.display()
                    )
                })?
                .to_rgb8();
            let t1 = Instant::now();
            stages.camera.push(t1 - t0);
            let pixels = camera
                .preprocess(&img)
                .map_err(|e| format!("frame {k} ({}): {e}", path.display()))?;
            let t2 = Instant::now();
            stages.preprocess.push(t2 - t1);
            let features = camera
                .forward_counted(pixels)
                .map_err(|e| format!("frame {k}: the ViT: {e}"))?;
            let t3 = Instant::now();
            stages.vit.push(t3 - t2);
            let frame = k as u32;
            let t4 = if camera.host_bottleneck() {
                let mut f = model
                    .begin_frame(&mut bn_scratch)
                    .map_err(|e| format!("frame {k}: {e:?}"))?;
                f.push(Features::F16Le(&features))
                    .map_err(|e| format!("frame {k}: {e:?}"))?;
                let p = f.finish().map_err(|e| format!("frame {k}: {e:?}"))?;
                let t = Instant::now();
                stages.bottleneck.push(t - t3);
                input.extend(host.bottleneck(frame, p.bottleneck())?);
                t
            } else {
                let tokens = LinkHost::max_tokens_per_chunk(embed);
                for p in host.feature_packets(frame, &features, embed, tokens)? {
                    input.extend(p);
                }
                t3
            };
            let t5 = Instant::now();
            stages.link_send.push(t5 - t4);
            sent_at.push(t5);
        }
        let mut cursor = 0;
        'tick: loop {
            let mut ws = Workspace::new(&mut scratch);
            loop {
                let p = ctl.poll_and_decide(&mut ws, &input[cursor..], now);
                cursor += p.consumed;
                stages.faults += u64::from(p.fault.is_some());
                if let (Some(out), Some(d)) = (p.stepped, p.decided) {
                    stages.commands += 1;
                    if let Some(t) = sent_at.get(d.observation as usize) {
                        stages.round_trip.push(t.elapsed());
                    }
                    if let (true, Some(t)) = (real_time, captured_at.get(d.observation as usize)) {
                        let latency = t.elapsed();
                        deadlines.late += usize::from(latency > PERIOD);
                        deadlines.latency.push(latency);
                    }
                    decided.push(Decided {
                        frame: d.observation,
                        action: out.action,
                        logits: out.logits().to_vec(),
                        v: p.command.v,
                        w: p.command.w,
                    });
                }
                if cursor == input.len() {
                    break 'tick;
                }
                if ws.is_spent() {
                    break;
                }
            }
        }
        while let Some(f) = ctl.take_fault() {
            faults.push(format!("{:.2} s: {f:?}", now_us as f64 / 1e6));
        }
        if real_time {
            let next = start + Duration::from_micros((tick + 1) * 1_000_000 / HZ);
            let now = Instant::now();
            let lag = now.saturating_duration_since(next);
            deadlines.max_lag = deadlines.max_lag.max(lag);
            deadlines.final_lag = lag;
            deadlines.lagging_ticks += u64::from(lag > Duration::from_micros(1_000_000 / HZ));
            deadlines.ticks += 1;
            if next > now {
                std::thread::sleep(next - now);
            }
        }
    }
    deadlines.due = Some(frames.len() as u64);
    for f in &faults {
        println!("fault raised by the controller at {f}");
    }
    Ok(decided)
}
