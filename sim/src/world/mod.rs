//! Worlds: a map with its configuration space ([`World`]), the occupancy grid, where it comes
//! from (the procedural generator, ROS `map_server` files) and the geodesic distances on its
//! inflated copy.

pub(crate) mod cell_walk;
pub mod clearance;
pub mod generate;
pub mod geodesic;
pub mod grid;
pub mod map_server;

pub use geodesic::{path_length, DistanceField};
pub use grid::{Cell, Grid};

use crate::config::RobotConfig;

/// A map and its configuration space.
#[derive(Clone, Debug)]
pub struct World {
    pub name: String,
    pub grid: Grid,
    pub inflated: Grid,
    /// Inflated by the radius alone: where the centre can be at all.
    pub footprint: Grid,
    /// Distance from each cell to the nearest obstacle, for the lidar.
    pub clearance: Vec<f32>,
}

impl World {
    pub fn new(name: impl Into<String>, grid: Grid, robot: &RobotConfig) -> Self {
        let inflated = grid.inflate(robot.radius + robot.planning_margin);
        World {
            name: name.into(),
            clearance: clearance::distance_transform(&grid),
            footprint: grid.inflate(robot.radius),
            grid,
            inflated,
        }
    }
}
