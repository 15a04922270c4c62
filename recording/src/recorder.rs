//! The recorder: an MCAP file written as the loop runs, every channel of [`TOPICS`] created
//! up front with its schema. It writes to `NAME.partial` beside the target and renames on
//! [`Recorder::finish`]; dropped unfinished (an error on the way), it removes the partial
//! file, so no half-written recording is ever left under the name asked for.
//!
//! Log times are a session clock: each episode's plant time, shifted to start a second after
//! the previous episode ended, so a whole session plays as one timeline in Foxglove.

use sim::stages::percentiles;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use firmware_bridge::wire::{FaultCode, LidarSummary, Status};
use half::f16;
use mcap::records::{MessageHeader, Metadata};
use serde::Serialize;
use serde_json::{json, Value};
use sim::deployed::Stages;
use sim::metrics::EpisodeResult;
use sim::observer::{Observer, Sent, Stepped, Tick};
use sim::plant::Plant;

use crate::error::RecordingError;
use crate::schemas::{schema, TOPICS};

/// What the recording says ran (its `/session` message and metadata record).
#[derive(Clone, Debug, Serialize)]
pub struct Session {
    /// `drive (in-process)`, `drive (firmware ...)`, `sim --record`.
    pub source: String,
    pub blob: String,
    /// SHA-256 of the blob, hex (replay refuses another blob).
    pub model_id: String,
    pub projector: String,
    /// The lidar agent's beams (0 for a feature agent).
    pub beams: usize,
    pub seed: u64,
    pub episodes: usize,
}

pub struct Recorder {
    path: PathBuf,
    partial: PathBuf,
    writer: Option<mcap::Writer<BufWriter<File>>>,
    /// Channel ids, in [`TOPICS`]' order.
    channels: Vec<u16>,
    sequence: u32,
    /// The session clock's offset of the episode under way, and where the last one ended (ns).
    offset_ns: u64,
    end_ns: u64,
    last_ns: u64,
    episode: usize,
    /// The policy's latest velocity: the raw command before the supervisor.
    raw: Option<(f32, f32)>,
    /// The episode's start, written with the polar goal the host sends.
    pending: Option<Value>,
    /// The first write error: the observer's calls cannot return one, `finish` does.
    error: Option<String>,
}

fn stamp(ns: u64) -> Value {
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

/// A planar pose as Foxglove's `Pose` (yaw about z).
fn pose(x: f64, y: f64, theta: f64) -> Value {
    let (s, c) = (theta / 2.0).sin_cos();
    json!({"position": {"x": x, "y": y, "z": 0.0},
           "orientation": {"x": 0.0, "y": 0.0, "z": s, "w": c}})
}

impl Recorder {
    /// Opens `path`'s partial file and writes the channels, their schemas and `session`.
    pub fn create(path: &Path, session: &Session) -> Result<Self, RecordingError> {
        let io = |e: std::io::Error| RecordingError::Io {
            path: path.to_path_buf(),
            message: e.to_string(),
        };
        let mut name = path.file_name().unwrap_or_default().to_os_string();
        name.push(".partial");
        let partial = path.with_file_name(name);
        let file = File::create(&partial).map_err(io)?;
        let options = mcap::WriteOptions::new()
            .compression(None)
            .profile("")
            .library(concat!("navpolicy recording ", env!("CARGO_PKG_VERSION")));
        let mut rec = Recorder {
            path: path.to_path_buf(),
            partial,
            writer: None,
            channels: Vec::new(),
            sequence: 0,
            offset_ns: 0,
            end_ns: 0,
            last_ns: 0,
            episode: 0,
            raw: None,
            pending: None,
            error: None,
        };
        let mcap = |e: mcap::McapError| RecordingError::Io {
            path: path.to_path_buf(),
            message: e.to_string(),
        };
        let mut w = options.create(BufWriter::new(file)).map_err(mcap)?;
        for (topic, name, _) in TOPICS {
            let text = serde_json::to_vec(&schema(name)).unwrap_or_default();
            let id = w.add_schema(name, "jsonschema", &text).map_err(mcap)?;
            let channel = w
                .add_channel(id, topic, "json", &BTreeMap::new())
                .map_err(mcap)?;
            rec.channels.push(channel);
        }
        let fields = serde_json::to_value(session).unwrap_or_default();
        let metadata = fields
            .as_object()
            .map(|o| {
                o.iter()
                    .map(|(k, v)| (k.clone(), v.as_str().map_or(v.to_string(), str::to_string)))
                    .collect()
            })
            .unwrap_or_default();
        w.write_metadata(&Metadata {
            name: "navpolicy".into(),
            metadata,
        })
        .map_err(mcap)?;
        rec.writer = Some(w);
        rec.write(0, "/session", &fields);
        rec.error.take().map_or(Ok(rec), |message| {
            Err(RecordingError::Io {
                path: path.to_path_buf(),
                message,
            })
        })
    }

    /// Writes the summary and footer and renames the partial file to the name asked for.
    pub fn finish(mut self) -> Result<PathBuf, RecordingError> {
        let io = |message: String| RecordingError::Io {
            path: self.path.clone(),
            message,
        };
        if let Some(e) = self.error.take() {
            return Err(io(e));
        }
        let mut w = self
            .writer
            .take()
            .ok_or_else(|| io("already finished".into()))?;
        w.finish().map_err(|e| io(e.to_string()))?;
        let file = w.into_inner();
        file.into_inner()
            .map_err(|e| io(e.to_string()))?
            .sync_all()
            .map_err(|e| io(e.to_string()))?;
        std::fs::rename(&self.partial, &self.path).map_err(|e| io(e.to_string()))?;
        Ok(self.path.clone())
    }

    /// The session time of plant time `t_us` in the episode under way.
    fn at(&self, t_us: u64) -> u64 {
        self.offset_ns + t_us * 1000
    }

    fn write(&mut self, ns: u64, topic: &str, message: &Value) {
        let Some(w) = self.writer.as_mut().filter(|_| self.error.is_none()) else {
            return;
        };
        let Some(k) = TOPICS.iter().position(|(t, _, _)| *t == topic) else {
            self.error = Some(format!("no channel {topic}"));
            return;
        };
        let data = serde_json::to_vec(message).unwrap_or_default();
        self.sequence += 1;
        self.last_ns = self.last_ns.max(ns);
        let header = MessageHeader {
            channel_id: self.channels[k],
            sequence: self.sequence,
            log_time: ns,
            publish_time: ns,
        };
        if let Err(e) = w.write_to_known_channel(&header, &data) {
            self.error = Some(e.to_string());
        }
    }

    /// One episode's stage latencies (drive's table, per episode).
    pub fn record_stages(&mut self, s: &Stages) {
        let stages: Vec<Value> = [
            ("capture", &s.capture),
            ("camera", &s.camera),
            ("preprocess", &s.preprocess),
            ("vit", &s.vit),
            ("bottleneck", &s.bottleneck),
            ("link_send", &s.link_send),
            ("round_trip", &s.round_trip),
        ]
        .iter()
        .map(|(name, d)| {
            let (p50, p99, max) = percentiles(d).unwrap_or((f64::NAN, f64::NAN, f64::NAN));
            json!({"name": name, "n": d.len(), "p50_ms": p50, "p99_ms": p99, "max_ms": max})
        })
        .collect();
        let msg = json!({"episode": self.episode, "commands": s.commands,
            "statuses": s.statuses, "faults": s.faults, "stages": stages});
        self.write(self.last_ns, "/stages", &msg);
    }

    /// The polar goal sent (the firmware-in-the-loop path, which has no observer).
    pub fn record_goal(&mut self, r: f32, phi: f32) {
        Observer::goal(self, r, phi);
    }

    /// A decision the firmware reported (its `Command` uplink: frame and action, no logits
    /// or hidden state), with the odometry reading and the scan the host had sent it.
    pub fn record_firmware_decision(
        &mut self,
        t_us: u64,
        index: usize,
        frame: u32,
        action: u8,
        odometry: Option<&firmware_bridge::wire::Odometry>,
        scan_mm: &[u16],
    ) {
        let odometry = odometry.map(
            |o| json!({"seq": o.seq, "x": o.x, "y": o.y, "theta": o.theta, "v": o.v, "w": o.w}),
        );
        let msg = json!({"episode": self.episode, "index": index, "frame": frame,
            "action": action, "logits": [], "margin": null, "hidden_norm": null,
            "odometry": odometry, "input_mm": scan_mm});
        self.write(self.at(t_us), "/decision", &msg);
    }

    /// The supervised command of a tick whose decisions the recorder does not see (the
    /// firmware in the loop): what its poll log gave the wheels.
    pub fn record_wheels(&mut self, t_us: u64, v: f32, w: f32, faults: u16) {
        let msg = json!({"episode": self.episode, "raw": null, "supervised": [v, w],
            "faults": faults});
        self.write(self.at(t_us), "/command", &msg);
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if self.writer.is_some() {
            // Not finished: whatever was written is not a recording.
            self.writer = None;
            let _ = std::fs::remove_file(&self.partial);
        }
    }
}

impl Observer for Recorder {
    fn episode(&mut self, index: usize, plant: &Plant<'_>) {
        self.offset_ns = if self.last_ns == 0 && self.end_ns == 0 {
            0
        } else {
            self.end_ns.max(self.last_ns) + 1_000_000_000
        };
        self.episode = index;
        self.raw = None;
        let s = plant.spec.start;
        let (x, y, th) = (s.translation.x, s.translation.y, s.rotation.angle());
        let g = plant.spec.goal;
        let ns = self.at(0);
        self.pending = Some(json!({"episode": index, "map": plant.world.name,
            "start": [x, y, th], "goal": [g.x, g.y], "goal_r": null, "goal_phi": null}));
        let goal = json!({"timestamp": stamp(ns), "frame_id": "map", "pose": pose(g.x, g.y, 0.0)});
        self.write(ns, "/goal", &goal);
        // The odometry frame is the start pose (odometry reads zero there).
        let q = pose(x, y, th);
        let tf = json!({"timestamp": stamp(ns), "parent_frame_id": "map",
            "child_frame_id": "odom", "translation": q["position"],
            "rotation": q["orientation"]});
        self.write(ns, "/tf", &tf);
    }

    fn goal(&mut self, r: f32, phi: f32) {
        // The polar goal as it goes on the wire: what the controller's episode starts from.
        let mut msg = self
            .pending
            .take()
            .unwrap_or_else(|| json!({"episode": self.episode}));
        msg["goal_r"] = json!(r);
        msg["goal_phi"] = json!(phi);
        self.write(self.at(0), "/episode", &msg);
    }

    fn lidar(&mut self, t_us: u64, ranges_m: &[f64], summary: &LidarSummary) {
        let ns = self.at(t_us);
        if !ranges_m.is_empty() {
            // sim's lidar: beam i at -pi + i 2pi/N, counter-clockwise, in the robot's frame.
            let n = ranges_m.len() as f64;
            let pi = std::f64::consts::PI;
            let msg = json!({"timestamp": stamp(ns), "frame_id": "base_link",
                "pose": pose(0.0, 0.0, 0.0), "start_angle": -pi,
                "end_angle": -pi + (n - 1.0) * 2.0 * pi / n, "ranges": ranges_m,
                "intensities": []});
            self.write(ns, "/scan", &msg);
        }
        let msg = json!({"episode": self.episode, "sectors_mm": summary.ranges_mm});
        self.write(ns, "/lidar_summary", &msg);
    }

    fn camera(&mut self, t_us: u64, frame: u32, rgb: &[u8], width: u32, height: u32) {
        let ns = self.at(t_us);
        let msg = json!({"timestamp": stamp(ns), "frame_id": "camera", "width": width,
            "height": height, "encoding": "rgb8", "step": width * 3,
            "data": crate::base64::encode(rgb), "episode": self.episode, "frame": frame});
        self.write(ns, "/camera", &msg);
    }

    fn sent(&mut self, t_us: u64, frame: u32, observation: Sent<'_>) {
        let (kind, values): (&str, Vec<f32>) = match observation {
            Sent::Scan(mm) => (
                "scan_m",
                mm.iter().map(|&r| f32::from(r) / 1000.0).collect(),
            ),
            Sent::Features(b) => (
                "features",
                b.chunks_exact(2)
                    .map(|c| f16::from_le_bytes([c[0], c[1]]).to_f32())
                    .collect(),
            ),
            Sent::Bottleneck(v) => ("bottleneck", v.to_vec()),
        };
        let n = values.len().max(1) as f64;
        let mean = values.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
        let var = values
            .iter()
            .map(|&v| (f64::from(v) - mean).powi(2))
            .sum::<f64>()
            / n;
        let norm = values
            .iter()
            .map(|&v| f64::from(v).powi(2))
            .sum::<f64>()
            .sqrt();
        let min = values.iter().copied().fold(f32::INFINITY, f32::min);
        let max = values.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let msg = json!({"episode": self.episode, "frame": frame, "kind": kind,
            "values": values.len(), "min": min, "mean": mean, "max": max, "std": var.sqrt(),
            "norm": norm});
        self.write(self.at(t_us), "/observation", &msg);
    }

    fn stepped(&mut self, t_us: u64, s: &Stepped<'_>) {
        let d = &s.decision;
        let logits = s.output.logits();
        let mut sorted: Vec<f32> = logits.to_vec();
        sorted.sort_by(|a, b| b.total_cmp(a));
        let margin = match sorted.as_slice() {
            [a, b, ..] => a - b,
            _ => 0.0,
        };
        self.raw = Some(s.output.velocity);
        let o = d.odometry;
        let msg = json!({"episode": self.episode, "index": d.index, "frame": d.observation,
            "age_ms": d.age.as_secs_f32() * 1e3, "action": s.output.action,
            "velocity": [s.output.velocity.0, s.output.velocity.1], "logits": logits,
            "margin": margin, "hidden_norm": s.hidden_norm, "value": s.output.value,
            "reset": s.output.reset,
            "odometry": {"seq": d.odometry_seq, "x": o.x, "y": o.y, "theta": o.theta,
                "v": o.v, "w": o.w},
            "input_mm": s.input});
        self.write(self.at(t_us), "/decision", &msg);
    }

    fn tick(&mut self, t: &Tick) {
        let ns = self.at(t.t_us);
        let o = t.odometry;
        let odom = json!({"seq": o.seq, "x": o.x, "y": o.y, "theta": o.theta, "v": o.v,
            "w": o.w});
        self.write(ns, "/odometry", &odom);
        let p = json!({"timestamp": stamp(ns), "frame_id": "odom",
            "pose": pose(f64::from(o.x), f64::from(o.y), f64::from(o.theta))});
        self.write(ns, "/odom", &p);
        let (x, y, th) = t.pose;
        let q = pose(x, y, th);
        let tf = json!({"timestamp": stamp(ns), "parent_frame_id": "map",
            "child_frame_id": "base_link", "translation": q["position"],
            "rotation": q["orientation"]});
        self.write(ns, "/tf", &tf);
        let c = t.command;
        let msg = json!({"episode": self.episode, "frame": c.frame, "action": c.action,
            "raw": self.raw.map(|(v, w)| [v, w]), "supervised": [c.v, c.w],
            "faults": t.faults.0});
        self.write(ns, "/command", &msg);
    }

    fn fault(&mut self, t_us: u64, fault: &FaultCode) {
        let msg = json!({"episode": self.episode, "fault": fault});
        self.write(self.at(t_us), "/fault", &msg);
    }

    fn status(&mut self, t_us: u64, status: &Status) {
        let msg = json!({"episode": self.episode, "status": status});
        self.write(self.at(t_us), "/status", &msg);
    }

    fn stages(&mut self, stages: &Stages) {
        self.record_stages(stages);
    }

    fn finished(&mut self, result: &EpisodeResult) {
        if let Some(msg) = self.pending.take() {
            self.write(self.at(0), "/episode", &msg);
        }
        self.end_ns = self.at((result.time * 1e6) as u64).max(self.last_ns);
        let msg = json!({"episode": self.episode, "result": result});
        self.write(self.end_ns, "/episode_result", &msg);
    }
}

impl Session {
    /// The session of `model` (from the blob at `blob`) run by `source`.
    pub fn of(
        source: &str,
        blob: &Path,
        model: &policy_core::Model<'_>,
        seed: u64,
        episodes: usize,
    ) -> Self {
        let lidar = matches!(
            model.config().projector,
            policy_core::Projector::Lidar { .. }
        );
        Session {
            source: source.to_string(),
            blob: blob.display().to_string(),
            model_id: firmware_bridge::ModelId::of_model(model).to_string(),
            projector: format!("{:?}", model.config().projector)
                .split([' ', '{', '('])
                .next()
                .unwrap_or_default()
                .to_string(),
            beams: if lidar { model.config().tokens } else { 0 },
            seed,
            episodes,
        }
    }
}
