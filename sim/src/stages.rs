//! What the host's stages of a deployed episode took, and the uplinks it counted.

use std::time::Duration;

/// What the host's side of a deployed episode cost, stage by stage, on the wall clock (for
/// `policy-tools drive`'s latency table; no result depends on it), and the controller's
/// uplinks as the host saw them.
#[derive(Clone, Debug, Default)]
pub struct Stages {
    /// Taking the sensors off the plant: the lidar's scan (and its summary) and the odometry.
    pub capture: Vec<Duration>,
    /// The camera frame rendered from the plant (the RGB path; empty for the lidar agent).
    pub camera: Vec<Duration>,
    /// The scan reduced to the blob's beams in millimetres; a camera frame resized and
    /// normalised for the ViT.
    pub preprocess: Vec<Duration>,
    /// A camera frame's ViT forward pass (the RGB path; empty for the lidar agent).
    pub vit: Vec<Duration>,
    /// The projector run on the host to its bottleneck (the paper's split; empty when the
    /// controller runs the projector).
    pub bottleneck: Vec<Duration>,
    /// Framing the tick's packets and handing them to the wire.
    pub link_send: Vec<Duration>,
    /// From an observation's send to the controller's decision on it.
    pub round_trip: Vec<Duration>,
    /// Uplinks: decisions (the commands they set), statuses read back, faults raised.
    pub commands: u64,
    pub statuses: u64,
    pub faults: u64,
}

/// p50, p99 and max of `d` in ms (nearest rank), or `None` for no samples: drive's latency
/// table and the recording's `/stages`.
pub fn percentiles(d: &[Duration]) -> Option<(f64, f64, f64)> {
    let mut ms: Vec<f64> = d.iter().map(|d| d.as_secs_f64() * 1e3).collect();
    ms.sort_by(f64::total_cmp);
    let at = |q: f64| ms[((q * ms.len() as f64).ceil() as usize).clamp(1, ms.len()) - 1];
    (!ms.is_empty()).then(|| (at(0.5), at(0.99), ms[ms.len() - 1]))
}
