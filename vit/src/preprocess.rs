//! The paper's camera preprocessing: an RGB frame (160 x 120 on the robot) is up-scaled to fit
//! the encoder's input, keeping its aspect ratio, zero-padded (black, centred) to the full
//! input size, then normalised with the family's mean and std.
//!
//! Up-scaling is `F.interpolate(mode="bilinear", align_corners=False)` (no antialias) on
//! `[0, 1]` pixels; padding is applied before normalisation, so padded pixels hold
//! `-mean / std`. The 160 x 120 frame becomes 224 x 168 inside 224 x 224 (28 rows above and
//! below), 336 x 252 for DUNE, and 192 x 144 inside RADIO's 144 x 256 (32 columns each side).

use crate::error::{Result, VitError};
use crate::interpolate::{bilinear_taps, resize_hwc};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Preprocess {
    /// Encoder input (height, width).
    pub size: [usize; 2],
    pub mean: [f32; 3],
    pub std: [f32; 3],
}

/// Where the scaled frame sits inside the padded input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Placement {
    pub top: usize,
    pub left: usize,
    pub height: usize,
    pub width: usize,
}

/// Integer rounding of `a / b`, halves up.
fn round_div(a: usize, b: usize) -> usize {
    (2 * a + b) / (2 * b)
}

impl Preprocess {
    pub fn placement(&self, height: usize, width: usize) -> Placement {
        let [th, tw] = self.size;
        // Width-limited when tw / width <= th / height.
        let (h, w) = if tw * height <= th * width {
            (round_div(height * tw, width).min(th), tw)
        } else {
            (th, round_div(width * th, height).min(tw))
        };
        Placement {
            top: (th - h) / 2,
            left: (tw - w) / 2,
            height: h,
            width: w,
        }
    }

    /// `rgb`: row-major `(height, width, 3)` bytes. Returns `(3, H, W)` f32, channel-major.
    pub fn apply(&self, rgb: &[u8], height: usize, width: usize) -> Result<Vec<f32>> {
        if height == 0 || width == 0 || rgb.len() != height * width * 3 {
            return Err(VitError::Input(format!(
                "{} bytes is not a {height} x {width} RGB image",
                rgb.len()
            )));
        }
        let pixels: Vec<f32> = rgb.iter().map(|&v| v as f32 / 255.0).collect();
        let pl = self.placement(height, width);
        let th = bilinear_taps(height, pl.height, false, None);
        let tw = bilinear_taps(width, pl.width, false, None);
        let scaled = resize_hwc(&pixels, height, width, 3, &th, &tw);
        let [out_h, out_w] = self.size;
        let mut out = vec![0f32; 3 * out_h * out_w];
        for c in 0..3 {
            let plane = &mut out[c * out_h * out_w..(c + 1) * out_h * out_w];
            let pad = (0.0 - self.mean[c]) / self.std[c];
            plane.fill(pad);
            for y in 0..pl.height {
                for x in 0..pl.width {
                    let v = scaled[(y * pl.width + x) * 3 + c];
                    plane[(pl.top + y) * out_w + pl.left + x] = (v - self.mean[c]) / self.std[c];
                }
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_frame_placements_match_the_documented_ones() {
        let p = |h, w| Preprocess {
            size: [h, w],
            mean: [0.0; 3],
            std: [1.0; 3],
        };
        assert_eq!(
            p(224, 224).placement(120, 160),
            Placement {
                top: 28,
                left: 0,
                height: 168,
                width: 224
            }
        );
        assert_eq!(
            p(336, 336).placement(120, 160),
            Placement {
                top: 42,
                left: 0,
                height: 252,
                width: 336
            }
        );
        assert_eq!(
            p(144, 256).placement(120, 160),
            Placement {
                top: 0,
                left: 32,
                height: 144,
                width: 192
            }
        );
    }

    #[test]
    fn padding_is_black_before_normalisation() {
        let pre = Preprocess {
            size: [4, 4],
            mean: [0.5, 0.25, 0.0],
            std: [0.5, 0.25, 1.0],
        };
        let out = pre.apply(&[255u8; 2 * 4 * 3], 2, 4).unwrap();
        // Rows 0 and 3 are padding: (0 - mean) / std; rows 1-2 are white: (1 - mean) / std.
        assert_eq!(out[0], -1.0);
        assert_eq!(out[16], -1.0);
        assert_eq!(out[4], 1.0);
        assert_eq!(out[16 + 4], 3.0);
    }
}
