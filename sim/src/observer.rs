//! What a recorder sees of a deployed episode while it runs (`policy-tools drive --record`,
//! `sim --record`): the goal the host sends, every scan the lidar takes, every observation
//! sent, every decision with what it stepped on, the wheels' command and the supervisor's
//! faults at each physics tick, the faults and statuses the controller sends up. Every method
//! is a no-op by default, and nothing the episode does depends on the observer.

use firmware_bridge::wire::{Command, FaultCode, LidarSummary, Odometry, Status};
use firmware_bridge::{Decision, Faults};
use policy_core::StepOutput;

use crate::metrics::EpisodeResult;
use crate::plant::Plant;
use crate::stages::Stages;

/// An observation as the host sent it.
#[derive(Clone, Copy, Debug)]
pub enum Sent<'a> {
    /// A lidar agent's scan: the blob's beams in millimetres.
    Scan(&'a [u16]),
    /// A feature frame: P x E little-endian f16.
    Features(&'a [u8]),
    /// The projector's bottleneck computed on the host (the paper's split).
    Bottleneck(&'a [f32]),
}

/// A policy step the controller took.
#[derive(Clone, Copy, Debug)]
pub struct Stepped<'a> {
    pub decision: Decision,
    pub output: StepOutput,
    /// The recurrent state's L2 norm after the step.
    pub hidden_norm: f32,
    /// What the step's observation was (a scan: the one sent as `decision.observation`;
    /// empty for a feature frame, which the controller does not keep).
    pub input: &'a [u16],
}

/// One physics tick, after the wheels moved.
#[derive(Clone, Copy, Debug)]
pub struct Tick {
    /// Plant time at the start of the tick (µs).
    pub t_us: u64,
    /// The odometry reading the host sent at the tick (its seq the host's).
    pub odometry: Odometry,
    /// The supervised command the wheels got over the tick.
    pub command: Command,
    pub faults: Faults,
    /// The true pose (x, y, theta) at the end of the tick, in the map's frame.
    pub pose: (f64, f64, f64),
}

/// See the module's documentation. `t_us` is plant time.
pub trait Observer {
    /// Episode `index` starts on `plant` (called by the loop that runs the episodes).
    fn episode(&mut self, _index: usize, _plant: &Plant<'_>) {}
    /// Episode's end, with its result (called by the loop that runs the episodes).
    fn finished(&mut self, _result: &EpisodeResult) {}
    /// What the host's stages took over the episode (before [`Observer::finished`]).
    fn stages(&mut self, _stages: &Stages) {}
    /// The goal the host sends, polar from the start pose, as it goes on the wire.
    fn goal(&mut self, _r: f32, _phi: f32) {}
    /// A new lidar scan: its full ranges in metres (empty when the agent does not keep them)
    /// and the supervisor's sector summary.
    fn lidar(&mut self, _t_us: u64, _ranges_m: &[f64], _summary: &LidarSummary) {}
    /// Camera frame `frame` as captured (RGB8, row-major, `width` x `height`), before the
    /// ViT: the RGB path's sources show it here.
    fn camera(&mut self, _t_us: u64, _frame: u32, _rgb: &[u8], _width: u32, _height: u32) {}
    /// Observation `frame` went down the link.
    fn sent(&mut self, _t_us: u64, _frame: u32, _observation: Sent<'_>) {}
    fn stepped(&mut self, _t_us: u64, _step: &Stepped<'_>) {}
    fn tick(&mut self, _tick: &Tick) {}
    /// A fault the controller raised (what the firmware sends up as a `Fault` uplink).
    fn fault(&mut self, _t_us: u64, _fault: &FaultCode) {}
    /// The controller's status uplink (its link counters in it).
    fn status(&mut self, _t_us: u64, _status: &Status) {}
}

/// Sees nothing.
pub struct Unobserved;

impl Observer for Unobserved {}
