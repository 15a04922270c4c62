//! The camera frames of a recording (its `/camera` channel, Foxglove `RawImage`, rgb8), read
//! back for `policy-tools maps --recording`.

use std::path::Path;

use serde_json::Value;

use crate::error::RecordingError;
use crate::whole::{cut_short, read_whole};

/// One recorded camera frame: RGB8, row-major.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct CameraFrame {
    pub episode: u64,
    /// The observation id the host gave the frame.
    pub frame: u64,
    pub width: u32,
    pub height: u32,
    pub rgb: Vec<u8>,
}

/// Every `/camera` message of the recording at `path`, in order. A file without the closing
/// MCAP magic is cut short; a message whose image does not decode is named.
pub fn camera_frames(path: &Path) -> Result<Vec<CameraFrame>, RecordingError> {
    let bytes = read_whole(path)?;
    let cut = |message: String| cut_short(path, message);
    let stream = mcap::MessageStream::new(&bytes).map_err(|e| cut(e.to_string()))?;
    let mut out = Vec::new();
    for m in stream {
        let m = m.map_err(|e| cut(e.to_string()))?;
        if m.channel.topic != "/camera" {
            continue;
        }
        let bad = |message: String| RecordingError::Message {
            path: path.to_path_buf(),
            topic: "/camera".into(),
            sequence: m.sequence,
            message,
        };
        let v: Value = serde_json::from_slice(&m.data).map_err(|e| bad(e.to_string()))?;
        let dim = |k: &str| {
            v[k].as_u64()
                .and_then(|x| u32::try_from(x).ok())
                .ok_or_else(|| bad(format!("no `{k}`")))
        };
        let (width, height) = (dim("width")?, dim("height")?);
        if v["encoding"] != "rgb8" {
            return Err(bad(format!("encoding {} (rgb8 is read)", v["encoding"])));
        }
        let rgb = v["data"]
            .as_str()
            .and_then(crate::base64::decode)
            .ok_or_else(|| bad("`data` is not base64".into()))?;
        if rgb.len() != width as usize * height as usize * 3 {
            return Err(bad(format!(
                "{} bytes of data for {width} x {height} rgb8",
                rgb.len()
            )));
        }
        out.push(CameraFrame {
            episode: v["episode"].as_u64().unwrap_or_default(),
            frame: v["frame"].as_u64().unwrap_or_default(),
            width,
            height,
            rgb,
        });
    }
    Ok(out)
}
