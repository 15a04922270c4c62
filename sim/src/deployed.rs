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
use firmware_bridge::wire::{Odometry, WireError};
use firmware_bridge::{Controller, Mode, ModelId, SupervisorConfig, Workspace};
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

impl From<WireError> for PolicyError {
    fn from(e: WireError) -> Self {
        PolicyError::Wire(e)
    }
}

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

/// One episode of the deployed path, as set up: the policy, its supervisor, the step limit,
/// and the link's faults.
#[derive(Clone, Copy)]
pub struct Deployment<'m, 'b> {
    pub model: &'m Model<'b>,
    pub supervisor: SupervisorConfig,
    /// Agent steps before the episode is cut off.
    pub max_steps: u32,
    pub faults: FaultRates,
    /// Draws the link's faults.
    pub seed: u64,
}

/// What a deployed episode did.
#[derive(Clone, Debug)]
pub struct Deployed {
    pub ending: Ending,
    /// Every policy step the controller took, in order.
    pub steps: Vec<DeployedStep>,
}

impl Deployment<'_, '_> {
    /// Runs the episode `plant` holds with the policy in the loop: the host sends the
    /// features from `source` (a lidar blob gets the scan instead), the controller steps on
    /// what arrives, the wheels get its supervised command at every physics tick.
    pub fn run(
        &self,
        plant: &mut Plant<'_>,
        source: &mut dyn FeatureSource,
    ) -> Result<Deployed, PolicyError> {
        let model = self.model;
        let lidar_agent = matches!(model.config().projector, Projector::Lidar { .. });
        if lidar_agent {
            plant.keep_ranges();
        }
        let req = model.requirements();
        let mut scratch = vec![0f32; req.scratch_f32];
        let mut hidden = vec![0f32; req.hidden_f32];
        let mut ctl =
            Controller::new(model, &mut hidden, self.supervisor).map_err(PolicyError::Model)?;
        let mut host = SimHost::open(self, lidar_agent, source, plant)?;
        host.arrive(plant)?;
        let mut steps = Vec::new();
        let last_tick = u64::from(self.max_steps) * u64::from(TICKS_PER_STEP);
        let mut cursor = 0;
        loop {
            let mut ws = Workspace::new(&mut scratch);
            while !ws.is_spent() {
                let p = ctl.poll(&mut ws, &host.wire.bytes[cursor..], plant.now());
                cursor += p.consumed;
                if let Some(out) = p.stepped {
                    steps.push(host.step_taken(p.command.frame, out.action));
                    if ctl.mode() == Mode::Stopped {
                        let ending = Ending {
                            stopped: true,
                            steps: steps.len() as u32,
                            time: plant.seconds(),
                            final_distance: plant.goal_distance(),
                        };
                        return Ok(Deployed { ending, steps });
                    }
                }
                if cursor == host.wire.bytes.len() {
                    // The tick's input is consumed: the wheels get this tick's command.
                    plant.step((p.command.v, p.command.w), p.faults);
                    if plant.ticks() >= last_tick {
                        let ending = Ending {
                            stopped: false,
                            steps: host.frames_sent,
                            time: plant.seconds(),
                            final_distance: plant.goal_distance(),
                        };
                        return Ok(Deployed { ending, steps });
                    }
                    host.wire.bytes.clear();
                    cursor = 0;
                    host.arrive(plant)?;
                }
            }
        }
    }
}

/// The robot's host computer in the loop: it reads the plant's sensors, frames what the
/// controller needs with the one host end of the link, and sends it down the wire.
struct SimHost<'a, 'm, 'b> {
    model: &'m Model<'b>,
    lidar_agent: bool,
    source: &'a mut dyn FeatureSource,
    host: LinkHost,
    wire: Wire,
    frames_sent: u32,
    /// What was sent per frame (lidar agent): the scan and the odometry before it.
    sent: Vec<(Vec<u16>, Odometry)>,
}

impl<'a, 'm, 'b> SimHost<'a, 'm, 'b> {
    /// The session and the goal (polar, relative to the start pose), past the faults.
    fn open(
        d: &Deployment<'m, 'b>,
        lidar_agent: bool,
        source: &'a mut dyn FeatureSource,
        plant: &Plant<'_>,
    ) -> Result<Self, PolicyError> {
        let mut host = LinkHost::new();
        let mut wire = Wire::new(d.faults, d.seed ^ 0x6c69_6e6b);
        wire.send_reliably(&host.hello(1, ModelId::of_model(d.model))?);
        let to_goal = plant.spec.goal - plant.spec.start.translation.vector;
        let r = to_goal.norm() as f32;
        let phi = wrap(to_goal.y.atan2(to_goal.x) - plant.spec.start.rotation.angle()) as f32;
        wire.send_reliably(&host.goal(r, phi)?);
        Ok(SimHost {
            model: d.model,
            lidar_agent,
            source,
            host,
            wire,
            frames_sent: 0,
            sent: Vec::new(),
        })
    }

    /// What the host sends at this physics tick: odometry and a heartbeat always, the lidar
    /// summary when the lidar has a new scan, and at each agent step the next frame (the
    /// lidar agent's scan, or features from the source).
    fn arrive(&mut self, plant: &mut Plant<'_>) -> Result<(), PolicyError> {
        self.wire.clock(plant.now().micros() / 1000);
        let o = plant.odometry();
        let odom = Odometry {
            x: o.x as f32,
            y: o.y as f32,
            theta: o.theta as f32,
            v: o.v as f32,
            w: o.w as f32,
        };
        let (summary, new) = plant.lidar();
        let ms = (plant.now().micros() / 1000) as u32;
        self.wire.send(&self.host.odometry(odom)?);
        self.wire.send(&self.host.heartbeat(ms)?);
        if new {
            self.wire.send(&self.host.lidar(summary)?);
        }
        if !plant.ticks().is_multiple_of(u64::from(TICKS_PER_STEP)) {
            return Ok(());
        }
        let frame = self.frames_sent;
        if self.lidar_agent {
            let beams = self.model.config().tokens;
            let ranges = plant.last_ranges();
            let mm = agent_scan_mm(ranges, beams).ok_or(PolicyError::ScanBeams {
                sim: ranges.len(),
                agent: beams,
            })?;
            self.wire.send(&self.host.scan(frame, &mm)?);
            self.sent.push((mm, odom));
        } else {
            let features = self
                .source
                .features(plant, frame)
                .map_err(|message| PolicyError::Features { frame, message })?;
            let embed = self.model.config().embed_dim;
            let tokens = LinkHost::max_tokens_per_chunk(embed);
            for p in self.host.feature_packets(frame, &features, embed, tokens)? {
                self.wire.send(&p);
            }
        }
        self.frames_sent += 1;
        Ok(())
    }

    /// The record of a step the controller took on `frame`.
    fn step_taken(&self, frame: u32, action: usize) -> DeployedStep {
        let (scan_mm, odometry) = self
            .sent
            .get(frame as usize)
            .cloned()
            .unwrap_or((Vec::new(), Odometry::default()));
        DeployedStep {
            frame,
            scan_mm,
            odometry,
            action,
        }
    }
}
