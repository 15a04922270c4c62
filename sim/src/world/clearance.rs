//! The exact Euclidean distance transform of the occupied cells (Felzenszwalb & Huttenlocher
//! 2012, two 1D passes of the lower envelope of parabolas), with the outside of the grid
//! counted as occupied. The lidar uses it to leap through free space: from any point of a
//! cell, no obstacle is nearer than the cell's value minus one cell diagonal.

use super::grid::Grid;

/// 1D squared distance transform of `f` (0 at sites, infinity elsewhere), with sites
/// assumed just outside both ends.
fn transform_1d(f: &[f64], out: &mut [f64]) {
    let n = f.len();
    // Positions and values of the envelope's parabolas, virtual sites at -1 and n included.
    let mut sites: Vec<(f64, f64)> = Vec::with_capacity(n + 2);
    sites.push((-1.0, 0.0));
    for (q, &v) in f.iter().enumerate() {
        if v.is_finite() {
            sites.push((q as f64, v));
        }
    }
    sites.push((n as f64, 0.0));
    let mut v: Vec<(f64, f64)> = Vec::with_capacity(sites.len());
    let mut z: Vec<f64> = Vec::with_capacity(sites.len() + 1);
    for &(q, fq) in &sites {
        loop {
            match v.last() {
                None => {
                    v.push((q, fq));
                    z.push(f64::NEG_INFINITY);
                    break;
                }
                Some(&(p, fp)) => {
                    let s = ((fq + q * q) - (fp + p * p)) / (2.0 * (q - p));
                    if s <= *z.last().unwrap_or(&f64::NEG_INFINITY) && v.len() > 1 {
                        v.pop();
                        z.pop();
                    } else {
                        v.push((q, fq));
                        z.push(s);
                        break;
                    }
                }
            }
        }
    }
    let mut k = 0;
    for (q, o) in out.iter_mut().enumerate() {
        let q = q as f64;
        while k + 1 < v.len() && z[k + 1] < q {
            k += 1;
        }
        let (p, fp) = v[k];
        *o = (q - p) * (q - p) + fp;
    }
}

/// Distance (m) from each cell's centre to the nearest occupied cell's centre.
pub fn distance_transform(grid: &Grid) -> Vec<f32> {
    let (w, h) = (grid.width(), grid.height());
    let mut cols = vec![0.0; w * h];
    let mut f = vec![0.0; h];
    let mut out = vec![0.0; h];
    for x in 0..w {
        for (y, v) in f.iter_mut().enumerate() {
            *v = if grid.is_occupied((x as isize, y as isize)) {
                0.0
            } else {
                f64::INFINITY
            };
        }
        transform_1d(&f, &mut out);
        for y in 0..h {
            cols[y * w + x] = out[y];
        }
    }
    let mut result = vec![0.0f32; w * h];
    let mut out = vec![0.0; w];
    for y in 0..h {
        transform_1d(&cols[y * w..(y + 1) * w], &mut out);
        for x in 0..w {
            result[y * w + x] = (out[x].sqrt() * grid.resolution()) as f32;
        }
    }
    result
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector2;

    #[test]
    fn matches_brute_force() {
        let mut g = Grid::new(23, 17, 0.1, Vector2::zeros());
        for (x, y) in [(3, 4), (10, 10), (11, 10), (20, 2), (7, 15)] {
            g.set((x, y), true);
        }
        let d = distance_transform(&g);
        for (x, y) in g.cells() {
            let mut best = f64::INFINITY;
            for (ox, oy) in (-1..=23).flat_map(|a| (-1..=17).map(move |b| (a, b))) {
                if g.is_occupied((ox, oy)) {
                    best = best.min((((x - ox).pow(2) + (y - oy).pow(2)) as f64).sqrt() * 0.1);
                }
            }
            let got = f64::from(d[y as usize * 23 + x as usize]);
            assert!((got - best).abs() < 1e-5, "({x}, {y}): {got} vs {best}");
        }
    }
}
