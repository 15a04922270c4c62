//! Everything a simulation run is configured with, as one JSON file whose missing fields take
//! the defaults (`SimConfig::default()` written out by `policy-tools sim --write-config`).

use firmware_bridge::supervisor::{Zone, Zones};
use firmware_bridge::SupervisorConfig;
use serde::{Deserialize, Serialize};

use crate::motion::MotionConfig;

/// The rates of the loop: physics and supervisor at 30 Hz, the agent at 3 Hz.
pub const PHYSICS_HZ: u32 = 30;
pub const AGENT_HZ: u32 = 3;
/// Physics ticks per agent decision.
pub const TICKS_PER_STEP: u32 = PHYSICS_HZ / AGENT_HZ;
pub const DT: f64 = 1.0 / PHYSICS_HZ as f64;

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RobotConfig {
    /// The footprint's radius (m).
    pub radius: f64,
    /// Extra clearance the planner keeps beyond the radius (m): radius + margin exceeds the
    /// supervisor's stop-zone half-width (0.3 m), so a planned path never trips it sideways.
    pub planning_margin: f64,
}

impl Default for RobotConfig {
    fn default() -> Self {
        RobotConfig {
            radius: 0.2,
            planning_margin: 0.15,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LidarConfig {
    /// Beams over 360 degrees, the first pointing backwards (-pi), counter-clockwise.
    pub beams: usize,
    pub max_range: f64,
    /// Standard deviation of the additive range noise (m).
    pub noise_std: f64,
    /// Scans per second (a 2D lidar turns at 5-15 Hz; the supervisor's lidar deadline is
    /// 250 ms). Rounded to a whole number of physics ticks.
    pub rate_hz: f64,
}

impl Default for LidarConfig {
    fn default() -> Self {
        LidarConfig {
            beams: 360,
            max_range: 8.0,
            noise_std: 0.01,
            rate_hz: 10.0,
        }
    }
}

/// The forward RGB camera of the egocentric view. No values are published for the paper's
/// robot: 160 x 120 is its camera's resolution; 70 degrees horizontal is a common robot RGB
/// camera's (a RealSense D435's colour sensor has 69); 0.6 m is a camera on a small indoor
/// robot's mast; 2.5 m is an office ceiling.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    pub width: u32,
    pub height: u32,
    /// Horizontal field of view (degrees); square pixels, so the vertical one follows.
    pub hfov_deg: f64,
    /// Height of the optical centre above the floor (m); the optical axis is level.
    pub height_m: f64,
    /// Height of the walls, where the ceiling is (m).
    pub wall_height: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            width: 160,
            height: 120,
            hfov_deg: 70.0,
            height_m: 0.6,
            wall_height: 2.5,
        }
    }
}

/// Noise on the wheel odometry the agent sees (the metrics use the true pose).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OdometryConfig {
    /// Relative standard deviation of the measured v and w per tick.
    pub scale_std: f64,
    /// Constant yaw-rate bias (rad/s), the usual cause of heading drift.
    pub yaw_bias: f64,
}

impl Default for OdometryConfig {
    fn default() -> Self {
        OdometryConfig {
            scale_std: 0.02,
            yaw_bias: 0.005,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EpisodeConfig {
    /// Geodesic start-goal distance range (m).
    pub min_geodesic: f64,
    pub max_geodesic: f64,
    /// Agent steps before the episode is cut.
    pub max_steps: u32,
    /// Success radius around the goal at the stop action (m), the paper's simulation value.
    pub success_radius: f64,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        EpisodeConfig {
            min_geodesic: 2.0,
            max_geodesic: 12.0,
            max_steps: 300,
            success_radius: 0.2,
        }
    }
}

/// The supervisor's lidar zones for the simulated robot (firmware-bridge's defaults are for a
/// 0.25 m half-length robot). The bridge tests each 22.5-degree sector's nearest return along
/// the sector's edges, so a wall parallel to the robot trips a zone of half-width `h` from a
/// lateral distance of about `h / 0.765`: with the stop zone's 0.22 m that is 0.29 m, inside
/// the planner's 0.35 m clearance, so a robot on its path is never held by a wall beside it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZonesConfig {
    pub stop_length: f32,
    pub stop_half_width: f32,
    pub slowdown_length: f32,
    pub slowdown_half_width: f32,
    pub slowdown_ratio: f32,
}

impl Default for ZonesConfig {
    /// Stop: 0.7^2 / (2 * 2.5) = 0.1 m of braking, 0.02 m of latency, the 0.2 m radius.
    fn default() -> Self {
        ZonesConfig {
            stop_length: 0.35,
            stop_half_width: 0.22,
            slowdown_length: 0.8,
            slowdown_half_width: 0.3,
            slowdown_ratio: 0.5,
        }
    }
}

/// Why a config file's text is not a [`SimConfig`]: the field's path (`odometry.scale_std`;
/// `.` for the top level) and serde's message (which names an unknown key and the keys
/// expected there).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConfigError {
    pub path: String,
    pub message: String,
}

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.path == "." {
            write!(f, "{}", self.message)
        } else {
            write!(f, "field `{}`: {}", self.path, self.message)
        }
    }
}

impl std::error::Error for ConfigError {}

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    pub motion: MotionConfig,
    pub robot: RobotConfig,
    pub lidar: LidarConfig,
    pub odometry: OdometryConfig,
    pub episode: EpisodeConfig,
    pub zones: ZonesConfig,
    pub camera: CameraConfig,
}

impl SimConfig {
    /// The supervisor as the simulated robot's controller runs it: the bridge's default
    /// limits and deadlines, the zones sized for this robot.
    pub fn supervisor(&self) -> SupervisorConfig {
        let z = &self.zones;
        SupervisorConfig {
            zones: Zones {
                stop: Zone {
                    length: z.stop_length,
                    half_width: z.stop_half_width,
                },
                slowdown: Zone {
                    length: z.slowdown_length,
                    half_width: z.slowdown_half_width,
                },
                slowdown_ratio: z.slowdown_ratio,
            },
            ..SupervisorConfig::default()
        }
    }

    /// Parses a config file's text. Every key must be one the config has (a typo is an
    /// error naming it and the keys known there, not a silently ignored key and a run on the
    /// defaults); a value of the wrong type is named by its path (`odometry.scale_std`).
    pub fn from_json(text: &str) -> Result<Self, ConfigError> {
        let mut de = serde_json::Deserializer::from_str(text);
        let config: SimConfig =
            serde_path_to_error::deserialize(&mut de).map_err(|e| ConfigError {
                path: e.path().to_string(),
                message: e.inner().to_string(),
            })?;
        de.end().map_err(|e| ConfigError {
            path: ".".into(),
            message: e.to_string(),
        })?;
        Ok(config)
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_round_trips_and_missing_fields_default() {
        let c = SimConfig::default();
        assert_eq!(SimConfig::from_json(&c.to_json()).unwrap(), c);
        let partial = SimConfig::from_json(r#"{"robot": {"radius": 0.3}}"#).unwrap();
        assert_eq!(partial.robot.radius, 0.3);
        assert_eq!(partial.robot.planning_margin, c.robot.planning_margin);
        assert_eq!(partial.motion, c.motion);
    }

    #[test]
    fn an_unknown_key_is_refused_naming_it_and_the_known_ones() {
        let e = SimConfig::from_json(r#"{"odometri": {"scale_std": 0.0}}"#).unwrap_err();
        let text = e.to_string();
        assert!(text.contains("unknown field `odometri`"), "{text}");
        assert!(
            text.contains("`odometry`") && text.contains("`camera`"),
            "{text}"
        );
        let e = SimConfig::from_json(r#"{"odometry": {"scale": 0.0}}"#).unwrap_err();
        assert_eq!(e.path, "odometry.scale");
        assert!(
            e.to_string()
                .contains("unknown field `scale`, expected `scale_std` or `yaw_bias`"),
            "{e}"
        );
        let e =
            SimConfig::from_json(r#"{"motion": {"linear": {"brake": {"damp": 1}}}}"#).unwrap_err();
        assert_eq!(e.path, "motion.linear.brake.damp", "{e}");
    }

    #[test]
    fn a_wrong_type_names_the_field_path() {
        let e = SimConfig::from_json(r#"{"odometry": {"scale_std": "0.1"}}"#).unwrap_err();
        assert_eq!(e.path, "odometry.scale_std");
        assert!(
            e.to_string()
                .starts_with("field `odometry.scale_std`: invalid type"),
            "{e}"
        );
        let e = SimConfig::from_json(r#"{"episode": {"max_steps": 300}} x"#).unwrap_err();
        assert!(e.to_string().contains("trailing characters"), "{e}");
    }
}
