//! # sim (navsim)
//!
//! A 2D closed-loop simulation of the deployed stack: worlds (procedural or ROS `map_server`),
//! a disc robot under a second-order motion model at 30 Hz below the 3 Hz agent, lidar,
//! collisions that never penetrate, episodes, reference agents, and the paper's metrics
//! (SR, SPL, SCT). The policy agent runs through firmware-bridge's `Controller`, its
//! supervisor fed from the simulated lidar, exactly as on the robot.

pub mod agent;
pub mod agent_scan;
pub mod config;
pub mod cost;
pub mod deployed;
pub mod episode;
pub mod lidar;
pub mod metrics;
pub mod motion;
pub mod noise;
pub mod observer;
pub mod plant;
pub mod reference;
pub mod render;
pub mod rest;
pub mod robot;
pub mod run;
pub mod sector_scan;
pub mod stages;
pub mod view;
pub mod world;
