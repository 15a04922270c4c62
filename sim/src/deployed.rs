//! The policy agent through the real deployment path: the host side (features, odometry,
//! lidar summary, heartbeat, the goal, encoded by firmware-bridge's encoder onto a possibly
//! faulty wire) -> firmware-bridge's `Controller` (policy-core step, watchdog, limiter, lidar
//! zones) -> the simulated wheels, with the controller polled at the 30 Hz physics rate and
//! the scratch lent per frame as firmware does.
//!
//! The features come from a [`FeatureSource`]. By default they are synthetic: no trained
//! visual agent exists yet, so each agent step sends a seeded random P x E frame
//! (test-support's `random_frame`, as f16). host-tools' `ViewEncoder` sends the rendered
//! egocentric view through a candle ViT instead (`policy-tools sim --encoder`). The loop, the
//! link, the supervisor and the dynamics are the real ones either way; what the policy
//! decides is not meaningful until a trained blob is in.

use std::fmt;

use firmware_bridge::wire::{Downlink, Goal, Heartbeat, Odometry, WireError};
use firmware_bridge::{Controller, Mode, SupervisorConfig, Workspace};
use half::f16;
use policy_core::{Model, StepError};

use crate::config::TICKS_PER_STEP;
use crate::host_link::{HostLink, LinkFaults, Wire};
use crate::plant::Plant;
use crate::reference::Ending;

#[derive(Debug)]
pub enum PolicyError {
    Model(StepError),
    Wire(WireError),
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
    let values = test_support::random_frame(model.config(), seed ^ (u64::from(frame) << 32));
    values
        .iter()
        .flat_map(|&v| f16::from_f32(v).to_le_bytes())
        .collect()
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
    faults: LinkFaults,
    seed: u64,
) -> Result<Ending, PolicyError> {
    let mut source = Synthetic { model, seed };
    run_policy_with(
        plant,
        model,
        supervisor,
        max_steps,
        faults,
        seed,
        &mut source,
    )
}

/// [`run_policy`] with the features from `source`; `seed` draws the link faults.
pub fn run_policy_with(
    plant: &mut Plant<'_>,
    model: &Model<'_>,
    supervisor: SupervisorConfig,
    max_steps: u32,
    faults: LinkFaults,
    seed: u64,
    source: &mut dyn FeatureSource,
) -> Result<Ending, PolicyError> {
    let req = model.requirements();
    let mut scratch = vec![0f32; req.scratch_f32];
    let mut hidden = vec![0f32; req.hidden_f32];
    let mut ctl = Controller::new(model, &mut hidden, supervisor).map_err(PolicyError::Model)?;
    let mut host = HostLink::new();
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
                      frames_sent: &mut u32|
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
        if plant.ticks().is_multiple_of(u64::from(TICKS_PER_STEP)) {
            let features =
                source
                    .features(plant, *frames_sent)
                    .map_err(|message| PolicyError::Features {
                        frame: *frames_sent,
                        message,
                    })?;
            for p in host
                .features(*frames_sent, &features, embed)
                .map_err(PolicyError::Wire)?
            {
                wire.send(&p);
            }
            *frames_sent += 1;
        }
        Ok(())
    };
    arrive(plant, &mut wire, &mut frames_sent)?;
    let mut steps = 0u32;
    loop {
        let mut ws = Workspace::new(&mut scratch);
        while !ws.is_spent() {
            let p = ctl.poll(&mut ws, &wire.bytes[cursor..], plant.now());
            cursor += p.consumed;
            if p.stepped.is_some() {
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
                arrive(plant, &mut wire, &mut frames_sent)?;
            }
        }
    }
}
