//! The lidar encoder: a 1D CNN over a 360-degree scan of P beams (E = 1 range in metres each),
//! every conv padded circularly by `kernel / 2` (the scan wraps around the robot) and followed
//! by the config's activation; the last conv's (C, L) output is the bottleneck, channel-major
//! as `x.flatten(1)` reads it.
//!
//! It does not stream: the first output of every layer needs the last beams of its input
//! (the circular padding), so nothing can be computed before the whole scan is in, and the
//! scan is only P floats (one link message), so keeping it costs nothing worth saving.
//!
//! A conv is a GEMM: the input windows of all output positions, gathered with the wrap-around
//! (c_in x k values each, in the weight's (c_in, k) order), times the (c_out, c_in k) weight,
//! so every dtype the blob allows for a weight matrix runs through the same kernels as the
//! rest of the model, accumulating in f32.

use core::fmt;

use super::kind::{check_only, check_range, Areas, Kind, KindRecord, Stream};
use crate::blob::tensor_id::TensorId;
use crate::blob::tensors::{Dtype, TensorList};
use crate::blob::views::{Linear, Tensors};
use crate::config::{
    Config, Conv1d, ConvStack, Projector, MAX_CONV_CHANNELS, MAX_CONV_KERNEL, MAX_CONV_LAYERS,
    MAX_CONV_STRIDE,
};
use crate::error::{BlobError, ConfigError};
use crate::math::activate;

/// The lidar encoder's parameters: its convolutions.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Lidar {
    pub convs: ConvStack,
}

impl From<Lidar> for Projector {
    fn from(k: Lidar) -> Self {
        Projector::Lidar { convs: k.convs }
    }
}

/// Sizes of the work area, per the config: `scan[P] | act[2 x ACT] | windows[WIN]`.
struct Sizes {
    /// Largest (positions x channels) output of a layer.
    act: usize,
    /// Largest (positions x c_in x k) window matrix of a layer.
    windows: usize,
}

fn sizes(convs: &ConvStack, beams: usize) -> Sizes {
    let (mut c_in, mut len) = (1, beams);
    let (mut act, mut windows) = (0, 0);
    for conv in convs.layers() {
        let out = conv.output_length(len);
        act = act.max(out * conv.channels);
        windows = windows.max(out * c_in * conv.kernel);
        (c_in, len) = (conv.channels, out);
    }
    Sizes { act, windows }
}

fn bad(layer: usize, field: &'static str, value: usize, expected: &'static str) -> ConfigError {
    ConfigError::BadConvLayer {
        layer,
        field,
        value,
        expected,
    }
}

impl Kind for Lidar {
    const CODE: u8 = 6;
    const NAME: &'static str = "lidar";
    const STREAMS: bool = false;
    const USES_EXTRA: bool = true;

    /// C_last x L_last, channel-major.
    fn bottleneck(&self, c: &Config) -> usize {
        let (channels, length) = self.convs.output(c.tokens);
        channels * length
    }

    fn work_len(&self, c: &Config) -> usize {
        let s = sizes(&self.convs, c.tokens);
        c.tokens + 2 * s.act + s.windows
    }

    fn validate(&self, c: &Config) -> Result<(), ConfigError> {
        check_only("embed_dim", c.embed_dim, 1)?;
        let layers = self.convs.layers();
        // A ConvStack holds at most MAX_CONV_LAYERS: this refuses an empty one.
        check_range("conv layers", layers.len(), MAX_CONV_LAYERS)?;
        let mut len = c.tokens;
        for (i, conv) in layers.iter().enumerate() {
            if conv.channels == 0 || conv.channels > MAX_CONV_CHANNELS {
                return Err(bad(i, "channels", conv.channels, "1..=256"));
            }
            if conv.kernel % 2 == 0 || conv.kernel > MAX_CONV_KERNEL {
                return Err(bad(i, "kernel", conv.kernel, "odd, 1..=63"));
            }
            if conv.kernel / 2 > len {
                return Err(bad(i, "kernel", conv.kernel, "a padding within the input"));
            }
            if conv.stride == 0 || conv.stride > MAX_CONV_STRIDE {
                return Err(bad(i, "stride", conv.stride, "1..=16"));
            }
            len = conv.output_length(len);
        }
        Ok(())
    }

    fn tensors(&self, _: &Config, list: &mut TensorList) {
        let mut c_in = 1;
        for (i, conv) in self.convs.layers().iter().enumerate() {
            let cols = c_in * conv.kernel;
            list.push(
                TensorId::lidar_conv_weight(i),
                Dtype::F16,
                conv.channels,
                cols,
            );
            list.push(TensorId::lidar_conv_bias(i), Dtype::F32, 1, conv.channels);
            c_in = conv.channels;
        }
    }

    /// `readouts` = the layer count, `heads` = a kernel per byte, `qk_dim` = a stride per
    /// byte, the last 8 bytes = a u16 channel count per layer (layer i at byte / pair i).
    fn encode(&self) -> KindRecord {
        let (mut kernels, mut strides, mut extra) = ([0u8; 4], [0u8; 4], [0u8; 8]);
        for (i, conv) in self.convs.layers().iter().enumerate() {
            kernels[i] = conv.kernel as u8;
            strides[i] = conv.stride as u8;
            extra[2 * i..2 * i + 2].copy_from_slice(&(conv.channels as u16).to_le_bytes());
        }
        KindRecord {
            flags: 0,
            readouts: self.convs.layers().len(),
            heads: u32::from_le_bytes(kernels) as usize,
            qk_dim: u32::from_le_bytes(strides) as usize,
            extra,
        }
    }

    fn decode(r: &KindRecord) -> Result<Self, ConfigError> {
        let n = r.readouts;
        check_range("conv layers", n, MAX_CONV_LAYERS)?;
        let kernels = (r.heads as u32).to_le_bytes();
        let strides = (r.qk_dim as u32).to_le_bytes();
        let mut layers = [Conv1d::default(); MAX_CONV_LAYERS];
        for (i, layer) in layers.iter_mut().enumerate() {
            let channels = u16::from_le_bytes([r.extra[2 * i], r.extra[2 * i + 1]]) as usize;
            let conv = Conv1d {
                channels,
                kernel: kernels[i] as usize,
                stride: strides[i] as usize,
            };
            if i >= n {
                // An unused layer is all zero, so one record has one meaning.
                for (field, value) in [
                    ("channels", conv.channels),
                    ("kernel", conv.kernel),
                    ("stride", conv.stride),
                ] {
                    if value != 0 {
                        return Err(bad(i, field, value, "0 (past the last layer)"));
                    }
                }
            }
            *layer = conv;
        }
        let convs = ConvStack::new(&layers[..n]).ok_or(ConfigError::OutOfRange {
            field: "conv layers",
            value: n,
            max: MAX_CONV_LAYERS,
        })?;
        Ok(Lidar { convs })
    }

    type Weights<'a> = Weights<'a>;

    fn weights<'a>(&self, t: &Tensors<'a>) -> Result<Weights<'a>, BlobError> {
        let mut convs = [None; MAX_CONV_LAYERS];
        for (i, slot) in convs.iter_mut().enumerate().take(self.convs.layers().len()) {
            *slot = Some(t.linear(TensorId::lidar_conv_weight(i), TensorId::lidar_conv_bias(i))?);
        }
        Ok(Weights {
            layers: self.convs,
            convs,
        })
    }

    fn describe(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "lidar (1D CNN, circular padding), layers")?;
        for (i, conv) in self.convs.layers().iter().enumerate() {
            let sep = if i == 0 { " " } else { ", " };
            write!(f, "{sep}{}k{}s{}", conv.channels, conv.kernel, conv.stride)?;
        }
        Ok(())
    }
}

/// The convolutions' weights, (c_out, c_in k) each, and their shapes.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Weights<'a> {
    pub layers: ConvStack,
    pub convs: [Option<Linear<'a>>; MAX_CONV_LAYERS],
}

/// Gathers, for each of `out_len` output positions, the `k` inputs per channel it reads:
/// `windows[(l c_in + ci) k + j] = x[((l s + j - k / 2) mod L) c_in + ci]`, x position-major.
fn gather_windows(
    x: &[f32],
    len: usize,
    c_in: usize,
    conv: &Conv1d,
    out_len: usize,
    windows: &mut [f32],
) {
    let (k, pad) = (conv.kernel, conv.kernel / 2);
    for (l, window) in windows.chunks_exact_mut(c_in * k).take(out_len).enumerate() {
        for (ci, taps) in window.chunks_exact_mut(k).enumerate() {
            for (j, tap) in taps.iter_mut().enumerate() {
                // pad <= len (validated), so the sum never goes below zero.
                let pos = (l * conv.stride + j + len - pad) % len;
                *tap = x.get(pos * c_in + ci).copied().unwrap_or(0.0);
            }
        }
    }
}

impl Stream for Weights<'_> {
    /// Keeps the ranges (E = 1, so token i is beam i).
    fn push(&self, _: &Config, index: usize, tokens: &[f32], areas: Areas<'_>) {
        if let Some(scan) = areas.work.get_mut(index..index + tokens.len()) {
            scan.copy_from_slice(tokens);
        }
    }

    fn finish(&self, c: &Config, areas: Areas<'_>) {
        let Areas { bottleneck, work } = areas;
        let beams = c.tokens;
        let s = sizes(&self.layers, beams);
        if beams == 0 || work.len() < beams + 2 * s.act + s.windows {
            return;
        }
        let (scan, rest) = work.split_at_mut(beams);
        let (even, rest) = rest.split_at_mut(s.act);
        let (odd, rest) = rest.split_at_mut(s.act);
        let windows = &mut rest[..s.windows];
        let (mut c_in, mut len) = (1, beams);
        let layers = self.layers.layers();
        for (i, (conv, m)) in layers.iter().zip(&self.convs).enumerate() {
            let Some(m) = m else { return };
            // Position-major activations, ping-ponging between the two halves.
            let (x, y): (&[f32], &mut [f32]) = match i % 2 {
                _ if i == 0 => (scan, even),
                1 => (even, odd),
                _ => (odd, even),
            };
            let out_len = conv.output_length(len);
            gather_windows(x, len, c_in, conv, out_len, windows);
            let y = &mut y[..out_len * conv.channels];
            m.weight.gemm(windows, out_len, m.bias, y, conv.channels);
            activate(c.activation, y);
            (c_in, len) = (conv.channels, out_len);
        }
        // The last layer's output, position-major, to the channel-major bottleneck.
        let last = if layers.len() % 2 == 1 { &*even } else { &*odd };
        for (l, column) in last.chunks_exact(c_in).take(len).enumerate() {
            for (ch, &v) in column.iter().enumerate() {
                if let Some(b) = bottleneck.get_mut(ch * len + l) {
                    *b = v;
                }
            }
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Two layers, the rest of the stack empty.
    pub(crate) fn sample() -> ConvStack {
        let layers = [
            Conv1d {
                channels: 8,
                kernel: 5,
                stride: 2,
            },
            Conv1d {
                channels: 200,
                kernel: 3,
                stride: 1,
            },
        ];
        ConvStack::new(&layers).expect("within MAX_CONV_LAYERS")
    }
}
