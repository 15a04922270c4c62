//! MCAP recordings of the deployed loop, and their replay: the library a ROS 2 node would
//! call beside the runtime (rosbag2's default storage is MCAP, and Foxglove opens it as it
//! is). [`Recorder`] is a `sim::observer::Observer`: `policy-tools drive --record` and
//! `sim --record` hand it to the deployed path, which shows it every scan, observation,
//! decision, tick, fault and status. [`replay()`] re-runs policy-core on the inputs a
//! recording's decisions stepped on and counts the actions that agree.

use std::path::PathBuf;

pub mod recorder;
pub mod replay;
pub mod schemas;

pub use recorder::{Recorder, Session};
pub use replay::{replay, Replay};
pub use schemas::TOPICS;

/// What is wrong with a recording, or with the blob asked to replay it.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{path}: {message}")]
    Io { path: PathBuf, message: String },
    #[error("{path}: not an MCAP file (no MCAP magic at its start)")]
    NotMcap { path: PathBuf },
    #[error("{path}: recording cut short ({message})")]
    CutShort { path: PathBuf, message: String },
    #[error("{path}: not a navpolicy recording ({message})")]
    NotNavpolicy { path: PathBuf, message: String },
    #[error("{path}: recorded with model {recorded}, the blob given is {given}")]
    WrongBlob {
        path: PathBuf,
        recorded: String,
        given: String,
    },
    #[error("{path}: {topic} message {sequence}: {message}")]
    Message {
        path: PathBuf,
        topic: String,
        sequence: u32,
        message: String,
    },
}
