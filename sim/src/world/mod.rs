//! Worlds: the occupancy grid, where it comes from (the procedural generator, ROS
//! `map_server` files) and the geodesic distances on its inflated copy.

pub mod clearance;
pub mod generate;
pub mod geodesic;
pub mod grid;
pub mod map_server;

pub use geodesic::{path_length, DistanceField};
pub use grid::{Cell, Grid};
