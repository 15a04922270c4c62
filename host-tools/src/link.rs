//! The host end of the link to the safety controller (firmware-bridge's wire format): every
//! message a host sends, framed and ready for the UART/SPI, built on firmware-bridge's own
//! encoder so the two ends cannot drift apart.

use firmware_bridge::encoder::MAX_FRAMED;
use firmware_bridge::wire::{BottleneckFrame, Downlink, Goal, Heartbeat, LidarSummary, Odometry};
use firmware_bridge::HostEncoder;

use crate::error::ToolError;

/// Numbers, encodes and frames the host's messages; each call returns the bytes to send.
pub struct LinkHost {
    encoder: HostEncoder,
    buf: Vec<u8>,
}

impl Default for LinkHost {
    fn default() -> Self {
        Self::new()
    }
}

fn wire(e: impl std::fmt::Debug) -> ToolError {
    ToolError::Usage(format!("link encoding: {e:?}"))
}

impl LinkHost {
    pub fn new() -> Self {
        LinkHost {
            encoder: HostEncoder::new(),
            buf: vec![0; MAX_FRAMED],
        }
    }

    /// Any downlink message, framed with the next seq.
    pub fn send(&mut self, msg: &Downlink<'_>) -> Result<Vec<u8>, ToolError> {
        let n = self.encoder.encode(msg, &mut self.buf).map_err(wire)?;
        Ok(self.buf[..n].to_vec())
    }

    /// Opens a session for the model with this blob checksum.
    pub fn hello(&mut self, session: u32, model_checksum: u32) -> Result<Vec<u8>, ToolError> {
        let n = self
            .encoder
            .hello(session, model_checksum, &mut self.buf)
            .map_err(wire)?;
        Ok(self.buf[..n].to_vec())
    }

    pub fn goal(&mut self, r: f32, phi: f32) -> Result<Vec<u8>, ToolError> {
        self.send(&Downlink::Goal(Goal { r, phi }))
    }

    pub fn odometry(&mut self, odom: [f32; 5]) -> Result<Vec<u8>, ToolError> {
        let [x, y, theta, v, w] = odom;
        self.send(&Downlink::Odometry(Odometry { x, y, theta, v, w }))
    }

    pub fn heartbeat(&mut self, host_time_ms: u32) -> Result<Vec<u8>, ToolError> {
        self.send(&Downlink::Heartbeat(Heartbeat { host_time_ms }))
    }

    pub fn lidar(&mut self, scan: LidarSummary) -> Result<Vec<u8>, ToolError> {
        self.send(&Downlink::Lidar(scan))
    }

    /// One frame of extracted features (P x E little-endian f16, token-major) as chunks of
    /// `tokens_per_chunk` tokens.
    pub fn features(
        &mut self,
        frame: u32,
        features: &[u8],
        embed_dim: usize,
        tokens_per_chunk: usize,
    ) -> Result<Vec<u8>, ToolError> {
        let mut out = Vec::new();
        let mut buf = std::mem::take(&mut self.buf);
        let r = self.encoder.feature_frame(
            frame,
            features,
            embed_dim,
            tokens_per_chunk,
            &mut buf,
            |p| out.extend_from_slice(p),
        );
        self.buf = buf;
        r.map_err(wire)?;
        Ok(out)
    }

    /// The projector's bottleneck computed on the host (PAP maps, LPR values).
    pub fn bottleneck(&mut self, frame: u32, values: &[f32]) -> Result<Vec<u8>, ToolError> {
        let data: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.send(&Downlink::Bottleneck(BottleneckFrame {
            frame,
            data: &data,
        }))
    }
}
