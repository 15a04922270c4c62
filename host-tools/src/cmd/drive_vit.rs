//! `drive`'s RGB path: the camera frame through the candle ViT as `extract` runs it, the
//! blob's projector run on the host to its bottleneck (the paper's split: ViT and projector on
//! the host, the bottleneck over the link, the GRU and heads on the controller), and the
//! wall-clock pacing that makes "3 Hz" mean something for a sim that could run faster or
//! slower than real time.

use std::collections::HashMap;
use std::error::Error;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::Args;
use firmware_bridge::wire::{FaultCode, LidarSummary, Status};
use policy_core::{AlignedBuf, Model, Projector};
use sim::metrics::EpisodeResult;
use sim::observer::{Observer, Sent, Stepped, Tick};
use sim::plant::Plant;
use sim::stages::Stages;
use sim_camera::ViewEncoder;

/// The RGB observation path and the pacing (flattened into `drive`'s flags).
#[derive(Args, Debug, Clone, Default)]
pub struct VitArgs {
    /// The RGB path: each decision's camera frame through this ViT (a preset as `extract`
    /// names it, e.g. dinov2-vits14), the projector's bottleneck on the host, the bottleneck
    /// over the link. Needs --weights or --random-vit.
    #[arg(long)]
    pub encoder: Option<String>,
    /// The ViT checkpoint for --encoder.
    #[arg(long, requires = "encoder", conflicts_with = "random_vit")]
    pub weights: Option<PathBuf>,
    /// The --encoder preset with random weights (timing the architecture; nothing is
    /// downloaded).
    #[arg(long, requires = "encoder")]
    pub random_vit: bool,
    /// JSON `VitConfig` overriding the --encoder preset (as extract's --config).
    #[arg(long, requires = "encoder")]
    pub vit_config: Option<PathBuf>,
    /// Instead of --blob: a paper-size config as `bench` names it (pap_k4, cap_k4, lpr_d4, ...)
    /// with random f16 weights (seed 7), its tokens and width the encoder's.
    #[arg(long, requires = "encoder", conflicts_with = "blob")]
    pub paper: Option<String>,
    /// With --encoder: send the features and let the controller run the projector, instead of
    /// the bottleneck computed on the host.
    #[arg(long, requires = "encoder")]
    pub features_on_link: bool,
    /// Pace the loop to the wall clock (a physics tick every 1/30 s, never ahead of it; behind
    /// it, the loop runs on without sleeping to catch up) and hold each decision to its
    /// deadline: 333 ms after the wall time its frame's capture tick began. The loop's lag
    /// behind the wall clock is reported too. The ViT then runs on a worker thread beside
    /// the ticking plant. Without it the loop runs as fast as it can.
    #[arg(long)]
    pub real_time: bool,
    /// With --real-time: run the ViT on the loop's thread (the plant and the link wait while
    /// it runs, then catch up) instead of on a worker thread beside the ticking plant.
    #[arg(long, requires = "real_time")]
    pub vit_on_loop_thread: bool,
}

impl VitArgs {
    /// The ViT for --encoder (None: the lidar agent), with the host bottleneck unless
    /// --features-on-link.
    pub fn encoder(&self) -> Result<Option<ViewEncoder>, Box<dyn Error>> {
        let Some(name) = self.encoder.as_deref() else {
            return Ok(None);
        };
        let config = self.vit_config.as_deref();
        let enc = match (&self.weights, self.random_vit) {
            (Some(w), _) => ViewEncoder::load(name, w, config)?,
            (None, true) => ViewEncoder::random(name, config)?,
            (None, false) => {
                return Err(format!("--encoder {name} needs --weights FILE or --random-vit").into())
            }
        };
        Ok(Some(enc.with_host_bottleneck(!self.features_on_link)))
    }

    /// A name for the ViT in the session record.
    pub fn label(&self) -> String {
        match (&self.encoder, &self.weights) {
            (Some(e), Some(w)) => format!("{e} ({})", w.display()),
            (Some(e), None) => format!("{e} (random weights)"),
            _ => String::new(),
        }
    }
}

/// The blob `drive` runs: --blob's file, or --paper's random paper-size model at the encoder's
/// shape (its name stands for the path in the report and the session record).
pub fn load_blob(
    blob: Option<&Path>,
    paper: Option<&str>,
    encoder: Option<&ViewEncoder>,
) -> Result<(AlignedBuf, PathBuf), Box<dyn Error>> {
    match (blob, paper, encoder) {
        (Some(path), _, _) => {
            let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
            Ok((AlignedBuf::from_bytes(&bytes), path.to_path_buf()))
        }
        (None, Some(name), Some(enc)) => {
            let (_, mut config) = step_bench::paper_configs()
                .into_iter()
                .find(|(n, _)| *n == name)
                .ok_or_else(|| {
                    let known: Vec<_> = step_bench::paper_configs()
                        .iter()
                        .map(|(n, _)| *n)
                        .collect();
                    format!("--paper {name}: known configs: {}", known.join(", "))
                })?;
            let v = enc.config();
            let p = v.patch_size.max(1);
            config.tokens = (v.input_size[0] / p) * (v.input_size[1] / p) + v.num_registers;
            config.embed_dim = v.embed_dim;
            let bytes = step_bench::random_blob_at(&config, quantize::Precision::F16, 7)?;
            Ok((
                AlignedBuf::from_bytes(&bytes),
                PathBuf::from(format!("paper-{name}-random-seed7")),
            ))
        }
        _ => Err("drive needs --blob FILE (or, with --encoder, --paper NAME)".into()),
    }
}

/// Refuses a blob that cannot take the encoder's frames (or a lidar blob without one).
pub fn check_blob(model: &Model<'_>, encoder: Option<&ViewEncoder>) -> Result<(), String> {
    let lidar = matches!(model.config().projector, Projector::Lidar { .. });
    match encoder {
        None if !lidar => Err(
            "a visual blob needs its camera: --encoder NAME (--weights FILE or --random-vit)"
                .into(),
        ),
        None => Ok(()),
        Some(_) if lidar => Err("--encoder needs a visual blob, not a lidar agent's".into()),
        Some(e) => e.check(model).map_err(|m| format!("--encoder: {m}")),
    }
}

/// The 333 ms decision period.
pub const PERIOD: Duration = Duration::from_nanos(333_333_333);

/// What the pacing saw: each decision's latency from its frame's capture on the wall clock,
/// and how far the loop fell behind its tick times.
#[derive(Clone, Debug, Default)]
pub struct Deadlines {
    /// Per decision: wall time from the start of its frame's capture tick to the
    /// controller's decision on it.
    pub latency: Vec<Duration>,
    /// Decisions later than their frame's capture + 333 ms.
    pub late: usize,
    /// The largest lag of a tick behind its wall-clock time.
    pub max_lag: Duration,
    /// Ticks that started behind their time by more than a tick (33 ms).
    pub lagging_ticks: u64,
    /// The lag at the last tick.
    pub final_lag: Duration,
    /// Decisions due, when not one every tenth tick (`--images`: one a frame).
    pub due: Option<u64>,
    pub ticks: u64,
}

/// An observer that paces the episode to the wall clock (after every physics tick it sleeps
/// until the tick's time) and times each decision against its deadline, showing everything
/// to `inner` (the recorder) as it goes.
pub struct Pacer<'o> {
    pub inner: &'o mut dyn Observer,
    pub deadlines: &'o mut Deadlines,
    /// The wall time of the episode's plant time zero.
    start: Instant,
    /// When the tick under way began (the previous tick's end, after its sleep).
    tick_began: Instant,
    /// The wall time each frame's capture tick began.
    captured: HashMap<u32, Instant>,
}

impl<'o> Pacer<'o> {
    pub fn new(inner: &'o mut dyn Observer, deadlines: &'o mut Deadlines) -> Self {
        Pacer {
            inner,
            deadlines,
            start: Instant::now(),
            tick_began: Instant::now(),
            captured: HashMap::new(),
        }
    }

    fn wall_of(&self, t_us: u64) -> Instant {
        self.start + Duration::from_micros(t_us)
    }
}

/// Ticks are 1/30 s apart.
const TICK: Duration = Duration::from_nanos(33_333_333);

impl Observer for Pacer<'_> {
    fn episode(&mut self, index: usize, plant: &Plant<'_>) {
        self.start = Instant::now();
        self.captured.clear();
        self.inner.episode(index, plant);
    }
    fn finished(&mut self, result: &EpisodeResult) {
        self.inner.finished(result);
    }
    fn stages(&mut self, stages: &Stages) {
        self.inner.stages(stages);
    }
    fn goal(&mut self, r: f32, phi: f32) {
        // The first call of an episode's loop: plant time zero is now.
        self.start = Instant::now();
        self.tick_began = self.start;
        self.inner.goal(r, phi);
    }
    fn lidar(&mut self, t_us: u64, ranges_m: &[f64], summary: &LidarSummary) {
        self.inner.lidar(t_us, ranges_m, summary);
    }
    fn camera(&mut self, t_us: u64, frame: u32, rgb: &[u8], width: u32, height: u32) {
        self.captured.insert(frame, self.tick_began);
        self.inner.camera(t_us, frame, rgb, width, height);
    }
    fn sent(&mut self, t_us: u64, frame: u32, observation: Sent<'_>) {
        // A source without a camera (synthetic features): captured as it is sent.
        self.captured.entry(frame).or_insert(self.tick_began);
        self.inner.sent(t_us, frame, observation);
    }
    fn stepped(&mut self, t_us: u64, step: &Stepped<'_>) {
        if let Some(&at) = self.captured.get(&step.decision.observation) {
            let latency = at.elapsed();
            self.deadlines.late += usize::from(latency > PERIOD);
            self.deadlines.latency.push(latency);
        }
        self.inner.stepped(t_us, step);
    }
    fn tick(&mut self, tick: &Tick) {
        self.inner.tick(tick);
        // The tick began at t_us; the next begins a tick later.
        let now = Instant::now();
        let began = self.wall_of(tick.t_us);
        let lag = now.saturating_duration_since(began + TICK);
        self.deadlines.max_lag = self.deadlines.max_lag.max(lag);
        self.deadlines.final_lag = lag;
        self.deadlines.lagging_ticks += u64::from(lag > TICK);
        self.deadlines.ticks += 1;
        let next = began + TICK;
        if next > now {
            std::thread::sleep(next - now);
        }
        self.tick_began = Instant::now();
    }
    fn fault(&mut self, t_us: u64, fault: &FaultCode) {
        self.inner.fault(t_us, fault);
    }
    fn status(&mut self, t_us: u64, status: &Status) {
        self.inner.status(t_us, status);
    }
}

/// The pacing's summary lines for the end of the run.
pub fn print_deadlines(d: &Deadlines) {
    let pct = sim::stages::percentiles(&d.latency);
    match pct {
        Some((p50, p99, max)) => println!(
            "real-time pacing: {} decisions taken of {} due, {} later than their frame's capture + 333 ms \
             (capture to decision p50 {p50:.1} ms, p99 {p99:.1} ms, max {max:.1} ms); \
             the loop behind the wall clock by more than a tick at {} of {} ticks, \
             by {:.1} ms at worst, {:.1} ms at the end",
            d.latency.len(),
            d.due.unwrap_or(d.ticks.div_ceil(10)),
            d.late,
            d.lagging_ticks,
            d.ticks,
            d.max_lag.as_secs_f64() * 1e3,
            d.final_lag.as_secs_f64() * 1e3
        ),
        None => println!("real-time pacing: no decisions"),
    }
}

/// The ViT's mean process CPU per forward pass beside the wall-clock table.
pub fn print_vit_cpu(camera: &ViewEncoder) {
    if let Some((ms, n)) = camera.cpu_per_forward_ms() {
        println!(
            "ViT: {ms:.1} ms of process CPU per forward pass (mean of {n}; candle's threads: {})",
            candle_core::utils::get_num_threads()
        );
    }
}
