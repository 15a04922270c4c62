//! `torch.nn.functional.interpolate` on the CPU, reproduced for the modes the encoders use:
//! bicubic (plain and antialiased) and bilinear, with PyTorch's coordinate conventions.
//!
//! Coordinates and weights are computed in f32, as PyTorch's `opmath_t` is for f32 tensors;
//! only the scale itself is formed in f64 (`1.0 / scale_factor` in C++ double) and rounded.
//!
//! Resampling is separable: each axis gets a list of (source index, weight) taps per output
//! index, applied to a row-major `(outer, len, inner)` array. PyTorch's plain bicubic kernel
//! is written as a 4x4 stencil, but its taps factor into the same per-axis products.

/// Taps of one output index along one axis.
pub type Taps = Vec<(usize, f32)>;

/// `area_pixel_compute_scale`: the factor that maps output to input coordinates.
/// `scale_factor` is the value given to `F.interpolate(scale_factor=...)`, if any.
fn compute_scale(
    in_len: usize,
    out_len: usize,
    align_corners: bool,
    scale_factor: Option<f64>,
) -> f32 {
    if align_corners {
        if out_len > 1 {
            (in_len as f32 - 1.0) / (out_len as f32 - 1.0)
        } else {
            0.0
        }
    } else {
        match scale_factor {
            Some(s) if s > 0.0 => (1.0 / s) as f32,
            _ => in_len as f32 / out_len as f32,
        }
    }
}

/// `area_pixel_compute_source_index`: where output `o` samples the input, in input pixels.
fn source_coordinate(scale: f32, o: usize, align_corners: bool) -> f32 {
    if align_corners {
        scale * o as f32
    } else {
        scale * (o as f32 + 0.5) - 0.5
    }
}

fn cubic1(x: f32, a: f32) -> f32 {
    ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0
}

fn cubic2(x: f32, a: f32) -> f32 {
    ((a * x - 5.0 * a) * x + 8.0 * a) * x - 4.0 * a
}

/// Plain bicubic (`antialias=False`): Keys kernel with a = -0.75, four taps around
/// `floor(src)`, indices clamped to the border.
pub fn bicubic_taps(
    in_len: usize,
    out_len: usize,
    align_corners: bool,
    scale_factor: Option<f64>,
) -> Vec<Taps> {
    const A: f32 = -0.75;
    let scale = compute_scale(in_len, out_len, align_corners, scale_factor);
    (0..out_len)
        .map(|o| {
            let real = source_coordinate(scale, o, align_corners);
            let base = real.floor();
            let t = real - base;
            let coeffs = [
                cubic2(t + 1.0, A),
                cubic1(t, A),
                cubic1(1.0 - t, A),
                cubic2(2.0 - t, A),
            ];
            let last = in_len as i64 - 1;
            coeffs
                .iter()
                .enumerate()
                .map(|(k, &c)| {
                    let idx = (base as i64 - 1 + k as i64).clamp(0, last) as usize;
                    (idx, c)
                })
                .collect()
        })
        .collect()
}

/// Antialiased bicubic (`antialias=True`, `_upsample_bicubic2d_aa`): PIL's kernel with a = -0.5,
/// widened by the scale when downsampling, truncated at the borders and renormalised.
pub fn bicubic_aa_taps(in_len: usize, out_len: usize, scale_factor: Option<f64>) -> Vec<Taps> {
    const A: f32 = -0.5;
    let filter = |x: f32| {
        let x = x.abs();
        if x < 1.0 {
            cubic1(x, A)
        } else if x < 2.0 {
            cubic2(x, A)
        } else {
            0.0
        }
    };
    let scale = compute_scale(in_len, out_len, false, scale_factor);
    let support = if scale >= 1.0 { 2.0 * scale } else { 2.0 };
    let invscale = if scale >= 1.0 { 1.0 / scale } else { 1.0 };
    (0..out_len)
        .map(|o| {
            let center = scale * (o as f32 + 0.5);
            // C++ truncates toward zero before clamping, as `static_cast<int64_t>` does.
            let xmin = ((center - support + 0.5) as i64).max(0);
            let xmax = ((center + support + 0.5) as i64).min(in_len as i64);
            let mut taps: Vec<(usize, f32)> = (xmin..xmax)
                .map(|j| (j as usize, filter((j as f32 - center + 0.5) * invscale)))
                .collect();
            let total: f32 = taps.iter().map(|(_, w)| w).sum();
            if total != 0.0 {
                for t in taps.iter_mut() {
                    t.1 /= total;
                }
            }
            taps
        })
        .collect()
}

/// Bilinear (`antialias=False`).
pub fn bilinear_taps(
    in_len: usize,
    out_len: usize,
    align_corners: bool,
    scale_factor: Option<f64>,
) -> Vec<Taps> {
    let scale = compute_scale(in_len, out_len, align_corners, scale_factor);
    (0..out_len)
        .map(|o| {
            // Bilinear clamps below 0 (corners aligned, it never is).
            let src = source_coordinate(scale, o, align_corners).max(0.0);
            let i0 = (src as usize).min(in_len - 1);
            let i1 = if i0 + 1 < in_len { i0 + 1 } else { i0 };
            let l1 = src - i0 as f32;
            vec![(i0, 1.0 - l1), (i1, l1)]
        })
        .collect()
}

/// Resamples the middle axis of a row-major `(outer, in_len, inner)` array.
pub fn apply_taps(
    data: &[f32],
    outer: usize,
    in_len: usize,
    inner: usize,
    taps: &[Taps],
) -> Vec<f32> {
    let out_len = taps.len();
    let mut out = vec![0f32; outer * out_len * inner];
    for o in 0..outer {
        let src = &data[o * in_len * inner..(o + 1) * in_len * inner];
        for (j, tap) in taps.iter().enumerate() {
            let dst = &mut out[(o * out_len + j) * inner..(o * out_len + j + 1) * inner];
            for &(i, w) in tap {
                let row = &src[i * inner..(i + 1) * inner];
                for (d, s) in dst.iter_mut().zip(row) {
                    *d += w * s;
                }
            }
        }
    }
    out
}

/// Resamples a row-major `(h, w, c)` array to `(taps_h.len(), taps_w.len(), c)`: width first,
/// then height, as PyTorch's separable kernels do.
pub fn resize_hwc(
    data: &[f32],
    h: usize,
    w: usize,
    c: usize,
    taps_h: &[Taps],
    taps_w: &[Taps],
) -> Vec<f32> {
    let tmp = apply_taps(data, h, w, c, taps_w);
    apply_taps(&tmp, 1, h, taps_w.len() * c, taps_h)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_sizes_keep_values() {
        let data: Vec<f32> = (0..5).map(|v| v as f32 * 1.5 - 2.0).collect();
        for taps in [
            bicubic_taps(5, 5, false, None),
            bicubic_aa_taps(5, 5, None),
            bilinear_taps(5, 5, false, None),
            bilinear_taps(5, 5, true, None),
        ] {
            let out = apply_taps(&data, 1, 5, 1, &taps);
            for (a, b) in out.iter().zip(&data) {
                assert!((a - b).abs() < 1e-6, "{out:?} vs {data:?}");
            }
        }
    }

    #[test]
    fn antialias_weights_sum_to_one_and_widen_when_downsampling() {
        let taps = bicubic_aa_taps(37, 16, None);
        for t in &taps {
            let s: f32 = t.iter().map(|(_, w)| w).sum();
            assert!((s - 1.0).abs() < 1e-5);
        }
        // support 2 * 37/16 on each side: about 9 taps in the interior, plain bicubic has 4.
        assert!(taps[8].len() >= 9, "{}", taps[8].len());
        assert_eq!(bicubic_taps(37, 16, false, None)[8].len(), 4);
    }

    #[test]
    fn bilinear_align_corners_hits_the_ends() {
        let data = [0.0f32, 10.0];
        let out = apply_taps(&data, 1, 2, 1, &bilinear_taps(2, 5, true, None));
        assert_eq!(out, vec![0.0, 2.5, 5.0, 7.5, 10.0]);
    }
}
