//! The recording crate's errors: each names the file, and what in it is wrong.

use std::path::PathBuf;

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
