//! MCAP recordings of the deployed loop, and their replay: the library a ROS 2 node would
//! call beside the runtime (rosbag2's default storage is MCAP, and Foxglove opens it as it
//! is). [`Recorder`] is a `sim::observer::Observer`: `policy-tools drive --record` and
//! `sim --record` hand it to the deployed path, which shows it every scan, observation,
//! decision, tick, fault and status. [`replay()`] re-runs policy-core on the inputs a
//! recording's decisions stepped on and counts the actions that agree.

pub mod base64;
pub mod error;
pub mod frames;
pub mod recorder;
pub mod replay;
pub mod schemas;
mod whole;

pub use error::RecordingError;
pub use frames::{camera_frames, CameraFrame};
pub use recorder::{Recorder, Session};
pub use replay::{replay, Replay};
pub use schemas::TOPICS;
