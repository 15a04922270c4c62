//! The simulated side of the loop for one episode: the robot on the true grid, its sensors,
//! the clock, and the per-tick record (pose, speed, the wheel command, whether the supervisor
//! intervened) that the metrics and the pictures are made from.

use firmware_bridge::supervisor::Faults;
use firmware_bridge::wire::LidarSummary;
use firmware_bridge::Instant;
use seeded::Rng;
use serde::Serialize;

use crate::config::{SimConfig, PHYSICS_HZ};
use crate::episode::EpisodeSpec;
use crate::lidar;
use crate::robot::{OdometryReading, Robot};
use crate::sector_scan;
use crate::world::World;

/// One physics tick as it happened.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TickRecord {
    pub x: f32,
    pub y: f32,
    /// Actual linear speed at the end of the tick.
    pub speed: f32,
    /// The supervised wheel command held over the tick.
    pub cmd_v: f32,
    pub cmd_w: f32,
    /// The lidar zones or a stale source changed the policy's command.
    pub intervened: bool,
}

pub struct Plant<'a> {
    pub world: &'a World,
    pub spec: &'a EpisodeSpec,
    pub robot: Robot,
    config: SimConfig,
    rng: Rng,
    /// The lidar's range noise on its own stream: how many draws a scan makes depends on the
    /// geometry, and must not shift the odometry's noise.
    lidar_rng: Rng,
    tick: u64,
    pub trace: Vec<TickRecord>,
    /// The latest scan and the tick it was taken at.
    last_scan: Option<(u64, LidarSummary)>,
    /// The latest scan's ranges (m), for a lidar agent's observation, kept only when
    /// `keep_ranges` is set (the supervisor alone needs only the sector summary).
    last_ranges: Vec<f64>,
    keep_ranges: bool,
}

impl<'a> Plant<'a> {
    pub fn new(world: &'a World, spec: &'a EpisodeSpec, config: &SimConfig, mut rng: Rng) -> Self {
        let lidar_rng = Rng::new(rng.next_u64());
        Plant {
            world,
            spec,
            robot: Robot::new(
                spec.start,
                config.robot.radius,
                &config.motion,
                config.odometry,
            ),
            config: *config,
            rng,
            lidar_rng,
            tick: 0,
            trace: Vec::new(),
            last_scan: None,
            last_ranges: Vec::new(),
            keep_ranges: false,
        }
    }

    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    pub fn ticks(&self) -> u64 {
        self.tick
    }

    /// The simulated clock (microseconds at 30 Hz, exact on every tick).
    pub fn now(&self) -> Instant {
        Instant::from_micros(self.tick * 1_000_000 / u64::from(PHYSICS_HZ))
    }

    pub fn seconds(&self) -> f64 {
        self.tick as f64 / f64::from(PHYSICS_HZ)
    }

    /// Physics ticks between lidar scans.
    fn scan_period(&self) -> u64 {
        (f64::from(PHYSICS_HZ) / self.config.lidar.rate_hz.max(1e-3))
            .round()
            .max(1.0) as u64
    }

    /// The latest lidar scan, summarised for the supervisor, and whether it is new this
    /// tick (a scan is taken at the lidar's rate, from the true pose).
    pub fn lidar(&mut self) -> (LidarSummary, bool) {
        if let Some((at, s)) = self.last_scan {
            if self.tick < at + self.scan_period() {
                return (s, false);
            }
        }
        let s = self.scan();
        self.last_scan = Some((self.tick, s));
        (s, true)
    }

    /// A lidar scan at the true pose now, summarised for the supervisor (cast sector by
    /// sector: the loop needs only the summary).
    pub fn scan(&mut self) -> LidarSummary {
        if self.keep_ranges {
            let ranges = lidar::scan(
                &self.world.grid,
                &self.world.clearance,
                &self.robot.pose,
                &self.config.lidar,
                &mut self.lidar_rng,
            );
            let summary = lidar::summarize(&ranges, self.config.lidar.max_range);
            self.last_ranges = ranges;
            return summary;
        }
        sector_scan::scan_summary(
            &self.world.grid,
            &self.world.clearance,
            &self.robot.pose,
            &self.config.lidar,
            &mut self.lidar_rng,
        )
    }

    /// Keep every scan's full ranges from now on (a lidar agent observes them): each scan is
    /// then cast beam by beam and the supervisor's summary made from those same ranges.
    pub fn keep_ranges(&mut self) {
        self.keep_ranges = true;
    }

    /// The ranges (m) of the latest scan, beam order of `lidar::scan` (empty before one, or
    /// without [`Plant::keep_ranges`]).
    pub fn last_ranges(&self) -> &[f64] {
        &self.last_ranges
    }

    pub fn odometry(&self) -> OdometryReading {
        self.robot.odometry()
    }

    /// One physics tick under the supervised command.
    pub fn step(&mut self, cmd: (f32, f32), faults: Faults) {
        let t = self.robot.tick(
            &self.world.grid,
            f64::from(cmd.0),
            f64::from(cmd.1),
            &mut self.rng,
        );
        let p = self.robot.position();
        let zones = Faults::STOP_ZONE | Faults::SLOWDOWN_ZONE;
        self.trace.push(TickRecord {
            x: p.x as f32,
            y: p.y as f32,
            speed: t.v as f32,
            cmd_v: cmd.0,
            cmd_w: cmd.1,
            intervened: faults.0 & zones != 0 || faults.stops(),
        });
        self.tick += 1;
    }

    /// Distance from the true position to the goal.
    pub fn goal_distance(&self) -> f64 {
        (self.robot.position() - self.spec.goal).norm()
    }
}
