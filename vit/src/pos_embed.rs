//! Absolute position embeddings resampled to the input's patch grid, as each family does it.

use crate::config::PosInterp;
use crate::error::{Result, VitError};
use crate::interpolate::{bicubic_aa_taps, bicubic_taps, bilinear_taps, resize_hwc};

/// A learned position grid, row-major `(rows, cols, dim)`.
#[derive(Clone, Debug)]
pub struct PosGrid {
    pub rows: usize,
    pub cols: usize,
    pub dim: usize,
    pub data: Vec<f32>,
}

impl PosGrid {
    /// Position embeddings for a `grid` of patches cut from an image of `pixels` (height, width),
    /// as `(grid.0 * grid.1) x dim`, row-major.
    pub fn resample(
        &self,
        interp: PosInterp,
        grid: (usize, usize),
        pixels: (usize, usize),
    ) -> Result<Vec<f32>> {
        let (gh, gw) = grid;
        match interp {
            PosInterp::None => Err(VitError::Config(
                "no absolute position grid for this family".into(),
            )),
            PosInterp::FromLayout => Err(VitError::Config(
                "pos_interp from_layout is resolved when the checkpoint loads".into(),
            )),
            PosInterp::Bicubic { antialias, offset } => {
                // dinov2's early-out: same number of patches and a square image.
                if gh * gw == self.rows * self.cols && pixels.0 == pixels.1 {
                    return Ok(self.data.clone());
                }
                let axis = |src: usize, dst: usize| -> Result<Vec<super::interpolate::Taps>> {
                    let scale_factor = if offset > 0.0 {
                        let s = (dst as f64 + offset) / src as f64;
                        let out = (src as f64 * s).floor() as usize;
                        if out != dst {
                            return Err(VitError::Config(format!(
                                "interpolate_offset {offset} maps a {src}-grid to {out} rows, not {dst}"
                            )));
                        }
                        Some(s)
                    } else {
                        None
                    };
                    Ok(if antialias {
                        bicubic_aa_taps(src, dst, scale_factor)
                    } else {
                        bicubic_taps(src, dst, false, scale_factor)
                    })
                };
                let th = axis(self.rows, gh)?;
                let tw = axis(self.cols, gw)?;
                Ok(resize_hwc(
                    &self.data, self.rows, self.cols, self.dim, &th, &tw,
                ))
            }
            PosInterp::Cpe { align_corners } => {
                if (gh, gw) == (self.rows, self.cols) {
                    return Ok(self.data.clone());
                }
                let m = gh.max(gw);
                let th = bilinear_taps(self.rows, m, align_corners, None);
                let tw = bilinear_taps(self.cols, m, align_corners, None);
                let square = resize_hwc(&self.data, self.rows, self.cols, self.dim, &th, &tw);
                // The top-left window of the square grid.
                let mut out = Vec::with_capacity(gh * gw * self.dim);
                for r in 0..gh {
                    let start = r * m * self.dim;
                    out.extend_from_slice(&square[start..start + gw * self.dim]);
                }
                Ok(out)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(rows: usize, cols: usize) -> PosGrid {
        let data = (0..rows * cols).map(|i| i as f32).collect();
        PosGrid {
            rows,
            cols,
            dim: 1,
            data,
        }
    }

    /// dinov2's interpolation (no antialiasing) with the scale `offset`.
    fn bicubic(offset: f64) -> PosInterp {
        PosInterp::Bicubic {
            antialias: false,
            offset,
        }
    }

    #[test]
    fn same_grid_square_image_is_untouched() {
        let g = ramp(4, 4);
        assert_eq!(g.resample(bicubic(0.1), (4, 4), (56, 56)).unwrap(), g.data);
    }

    #[test]
    fn cpe_crops_the_top_left_of_the_square_resize() {
        let g = ramp(4, 4);
        let out = g
            .resample(
                PosInterp::Cpe {
                    align_corners: false,
                },
                (2, 4),
                (32, 64),
            )
            .unwrap();
        // max dim 4 == grid size: the square resize is the identity, then the first 2 rows.
        assert_eq!(out, (0..8).map(|i| i as f32).collect::<Vec<_>>());
    }

    #[test]
    fn offset_that_changes_the_grid_is_an_error() {
        let g = ramp(4, 4);
        assert!(g.resample(bicubic(1.5), (2, 2), (28, 28)).is_err());
    }
}
