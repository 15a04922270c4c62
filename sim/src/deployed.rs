//! The policy agent through the real deployment path: the host side (features, odometry,
//! lidar summary, heartbeat, the goal, framed by firmware-bridge's host end, `LinkHost`, onto
//! link-model's possibly faulty `Wire`) -> firmware-bridge's `Controller` (policy-core step,
//! watchdog, limiter, lidar zones) -> the simulated wheels, with the controller polled at the
//! 30 Hz physics rate and the scratch lent per frame as firmware does.
//!
//! The features come from a [`FeatureSource`]. By default they are synthetic: no trained
//! visual agent exists yet, so each agent step sends a seeded random P x E frame
//! (seeded's `random_frame`, as f16). host-tools' `ViewEncoder` sends the rendered
//! egocentric view through a candle ViT instead (`policy-tools sim --encoder`). The loop, the
//! link, the supervisor and the dynamics are the real ones either way.
//!
//! A lidar agent (a blob of the `lidar` projector kind) gets the real observation instead: at
//! each agent step, the latest simulated scan reduced to the blob's beam count and sent as a
//! `Scan` in u16 millimetres (`agent_scan`), so a trained lidar blob drives through the same
//! link, controller and supervisor it would on the robot.

use std::fmt;

use firmware_bridge::host::LinkHost;
use firmware_bridge::wire::{Downlink, Goal, Heartbeat, Odometry, Scan, WireError};
use firmware_bridge::{Controller, Mode, SupervisorConfig, Workspace};
use half::f16;
use link_model::{FaultRates, Wire};
use policy_core::{Model, Projector, StepError};

use crate::agent_scan::agent_scan_mm;
use crate::config::TICKS_PER_STEP;
use crate::plant::Plant;
use crate::reference::Ending;

#[derive(Debug)]
pub enum PolicyError {
    Model(StepError),
    Wire(WireError),
    /// The sim's lidar beams do not reduce to the lidar blob's.
    ScanBeams {
        sim: usize,
        agent: usize,
    },
    /// The feature source (the host's encoder) failed on frame `frame`.
    Features {
        frame: u32,
        message: String,
    },
}

impl fmt::Display for PolicyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PolicyError::Model(e) => write!(f, "policy: {e:?}"),
            PolicyError::Wire(e) => write!(f, "link encoding: {e:?}"),
            PolicyError::ScanBeams { sim, agent } => write!(
                f,
                "the sim's {sim} lidar beams are not a multiple of the blob's {agent} \
                 (set lidar.beams in the sim config)"
            ),
            PolicyError::Features { frame, message } => {
                write!(f, "features of frame {frame}: {message}")
            }
        }
    }
}

impl std::error::Error for PolicyError {}

fn wrap(a: f64) -> f64 {
    a.sin().atan2(a.cos())
}

/// The synthetic features of one frame: P x E little-endian f16.
pub fn synthetic_features(model: &Model<'_>, seed: u64, frame: u32) -> Vec<u8> {
    let values = seeded::random_frame(model.config(), seed ^ (u64::from(frame) << 32));
    values
        .iter()
        .flat_map(|&v| f16::from_f32(v).to_le_bytes())
        .collect()
}

/// A policy step the controller took, with what the host had sent for it: a lidar agent's
/// scan and the odometry sent just before it (empty for a ViT agent's synthetic features).
#[derive(Clone, Debug, PartialEq)]
pub struct DeployedStep {
    pub frame: u32,
    pub scan_mm: Vec<u16>,
    pub odometry: Odometry,
    pub action: usize,
}

/// What the host sends as frame `frame`'s features (P x E little-endian f16), from the
/// plant as it is when the frame is captured: the synthetic frames, or a rendered view
/// through a ViT (host-tools' `ViewEncoder`).
pub trait FeatureSource {
    fn features(&mut self, plant: &Plant<'_>, frame: u32) -> Result<Vec<u8>, String>;
}

/// [`synthetic_features`] as a source.
pub struct Synthetic<'m, 'b> {
    pub model: &'m Model<'b>,
    pub seed: u64,
}

impl FeatureSource for Synthetic<'_, '_> {
    fn features(&mut self, _: &Plant<'_>, frame: u32) -> Result<Vec<u8>, String> {
        Ok(synthetic_features(self.model, self.seed, frame))
    }
}

/// One episode with the policy in the loop; `seed` draws the features and the link faults.
pub fn run_policy(
    plant: &mut Plant<'_>,
    model: &Model<'_>,
    supervisor: SupervisorConfig,
    max_steps: u32,
    faults: FaultRates,
    seed: u64,
) -> Result<Ending, PolicyError> {
    run_policy_recorded(
        plant,
        model,
        supervisor,
        max_steps,
        faults,
        seed,
        &mut Vec::new(),
    )
}

/// [`run_policy`], appending every step the controller took to `steps`.
pub fn run_policy_recorded(
    plant: &mut Plant<'_>,
    model: &Model<'_>,
    supervisor: SupervisorConfig,
    max_steps: u32,
    faults: FaultRates,
    seed: u64,
    steps: &mut Vec<DeployedStep>,
) -> Result<Ending, PolicyError> {
    let mut source = Synthetic { model, seed };
    drive(
        plant,
        model,
        supervisor,
        max_steps,
        faults,
        seed,
        &mut source,
        steps,
    )
}

/// [`run_policy`] with the features from `source`; `seed` draws the link faults.
pub fn run_policy_with(
    plant: &mut Plant<'_>,
    model: &Model<'_>,
    supervisor: SupervisorConfig,
    max_steps: u32,
    faults: FaultRates,
    seed: u64,
    source: &mut dyn FeatureSource,
) -> Result<Ending, PolicyError> {
    drive(
        plant,
        model,
        supervisor,
        max_steps,
        faults,
        seed,
        source,
        &mut Vec::new(),
    )
}

/// The loop: features from `source` (a lidar blob gets the scan instead), every step the
/// controller took appended to `steps_taken`.
#[allow(clippy::too_many_arguments)]
fn drive(
    plant: &mut Plant<'_>,
    model: &Model<'_>,
    supervisor: SupervisorConfig,
    max_steps: u32,
    faults: FaultRates,
    seed: u64,
    source: &mut dyn FeatureSource,
    steps_taken: &mut Vec<DeployedStep>,
) -> Result<Ending, PolicyError> {
    let lidar_agent = matches!(model.config().projector, Projector::Lidar { .. });
    if lidar_agent {
        plant.keep_ranges();
    }
    // What was sent per frame (lidar agent): the scan and the odometry before it.
    let mut sent: Vec<(Vec<u16>, Odometry)> = Vec::new();
    let req = model.requirements();
    let mut scratch = vec![0f32; req.scratch_f32];
    let mut hidden = vec![0f32; req.hidden_f32];
    let mut ctl = Controller::new(model, &mut hidden, supervisor).map_err(PolicyError::Model)?;
    let mut host = LinkHost::new();
    let mut wire = Wire::new(faults, seed ^ 0x6c69_6e6b);
    let embed = model.config().embed_dim;

    // Session and goal: polar, relative to the start pose.
    wire.send_reliably(
        &host
            .hello(1, firmware_bridge::ModelId::of_model(model))
            .map_err(PolicyError::Wire)?,
    );
    let d = plant.spec.goal - plant.spec.start.translation.vector;
    let goal = Goal {
        r: d.norm() as f32,
        phi: wrap(d.y.atan2(d.x) - plant.spec.start.rotation.angle()) as f32,
    };
    wire.send_reliably(
        &host
            .send(&Downlink::Goal(goal))
            .map_err(PolicyError::Wire)?,
    );

    let mut frames_sent = 0u32;
    let mut cursor = 0;
    let mut arrive = |plant: &mut Plant<'_>,
                      wire: &mut Wire,
                      frames_sent: &mut u32,
                      sent: &mut Vec<(Vec<u16>, Odometry)>|
     -> Result<(), PolicyError> {
        wire.clock(plant.now().micros() / 1000);
        let o = plant.odometry();
        let odom = Odometry {
            x: o.x as f32,
            y: o.y as f32,
            theta: o.theta as f32,
            v: o.v as f32,
            w: o.w as f32,
        };
        let (scan, new) = plant.lidar();
        let ms = (plant.now().micros() / 1000) as u32;
        for msg in [
            Downlink::Odometry(odom),
            Downlink::Heartbeat(Heartbeat { host_time_ms: ms }),
        ] {
            wire.send(&host.send(&msg).map_err(PolicyError::Wire)?);
        }
        if new {
            wire.send(
                &host
                    .send(&Downlink::Lidar(scan))
                    .map_err(PolicyError::Wire)?,
            );
        }
        if plant.ticks().is_multiple_of(u64::from(TICKS_PER_STEP)) && lidar_agent {
            let beams = model.config().tokens;
            let ranges = plant.last_ranges();
            let mm = agent_scan_mm(ranges, beams).ok_or(PolicyError::ScanBeams {
                sim: ranges.len(),
                agent: beams,
            })?;
            let data: Vec<u8> = mm.iter().flat_map(|r| r.to_le_bytes()).collect();
            let msg = Downlink::Scan(Scan {
                frame: *frames_sent,
                ranges_mm: &data,
            });
            wire.send(&host.send(&msg).map_err(PolicyError::Wire)?);
            sent.push((mm, odom));
            *frames_sent += 1;
        } else if plant.ticks().is_multiple_of(u64::from(TICKS_PER_STEP)) {
            let features =
                source
                    .features(plant, *frames_sent)
                    .map_err(|message| PolicyError::Features {
                        frame: *frames_sent,
                        message,
                    })?;
            let tokens = LinkHost::max_tokens_per_chunk(embed);
            for p in host
                .feature_packets(*frames_sent, &features, embed, tokens)
                .map_err(PolicyError::Wire)?
            {
                wire.send(&p);
            }
            *frames_sent += 1;
        }
        Ok(())
    };
    arrive(plant, &mut wire, &mut frames_sent, &mut sent)?;
    let mut steps = 0u32;
    loop {
        let mut ws = Workspace::new(&mut scratch);
        while !ws.is_spent() {
            let p = ctl.poll(&mut ws, &wire.bytes[cursor..], plant.now());
            cursor += p.consumed;
            if let Some(out) = p.stepped {
                let frame = p.command.frame;
                let (scan_mm, odometry) = sent
                    .get(frame as usize)
                    .cloned()
                    .unwrap_or((Vec::new(), Odometry::default()));
                steps_taken.push(DeployedStep {
                    frame,
                    scan_mm,
                    odometry,
                    action: out.action,
                });
                steps += 1;
                if ctl.mode() == Mode::Stopped {
                    return Ok(Ending {
                        stopped: true,
                        steps,
                        time: plant.seconds(),
                        final_distance: plant.goal_distance(),
                    });
                }
            }
            if cursor == wire.bytes.len() {
                // The tick's input is consumed: the wheels get this tick's command.
                plant.step((p.command.v, p.command.w), p.faults);
                if plant.ticks() >= u64::from(max_steps) * u64::from(TICKS_PER_STEP) {
                    return Ok(Ending {
                        stopped: false,
                        steps: frames_sent,
                        time: plant.seconds(),
                        final_distance: plant.goal_distance(),
                    });
                }
                wire.bytes.clear();
                cursor = 0;
                arrive(plant, &mut wire, &mut frames_sent, &mut sent)?;
            }
        }
    }
}
