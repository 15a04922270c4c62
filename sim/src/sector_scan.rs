//! The supervisor's 16-sector summary cast directly, sector by sector, without the full scan:
//! what the loop needs at the lidar's rate. It has the distribution of
//! `summarize(scan(..))`, the nearest noisy return per sector, but draws noise only for the
//! beams that could be that nearest return, and stops each beam where it no longer could.
//!
//! Why that is the same summary: the range noise is bounded (Box-Muller with `u1 >= 1e-12`
//! gives `|n| <= 7.44 sigma`, see `noise::gaussian`), so a beam whose true range is more than
//! twice that bound beyond the sector's nearest true return can never be the sector's nearest
//! noisy return. The noise values differ from a full scan's draws on the same stream, their
//! distribution does not.

use firmware_bridge::wire::{LidarSummary, LIDAR_NO_RETURN, LIDAR_SECTORS};
use nalgebra::{Isometry2, Vector2};
use seeded::Rng;

use crate::config::LidarConfig;
use crate::lidar::{scan, summarize, Field, Ray};
use crate::noise::gaussian;
use crate::world::Grid;

/// The largest |gaussian()| in units of sigma: sqrt(-2 ln 1e-12) = 7.434, rounded up.
pub const NOISE_BOUND_SIGMAS: f64 = 7.5;

/// Beams per sector kept on the stack; configs with more per sector spill to the heap.
const STACK_BEAMS: usize = 128;

/// The first pass casts every this many beams of a sector.
const SPARSE: usize = 4;

/// Rays in flight at once.
const LANES: usize = 4;

/// The summary of one scan at `pose`: beam `i` at `-pi + (i + 0.5) * 2pi / beams` as in
/// `lidar::scan`, sector `i * 16 / beams`, millimetres, `LIDAR_NO_RETURN` where no beam of
/// the sector returns within the range.
pub fn scan_summary(
    grid: &Grid,
    clearance: &[f32],
    pose: &Isometry2<f64>,
    c: &LidarConfig,
    rng: &mut Rng,
) -> LidarSummary {
    let mut out = LidarSummary {
        ranges_mm: [LIDAR_NO_RETURN; LIDAR_SECTORS],
    };
    let n = c.beams;
    if n == 0 {
        return out;
    }
    let Some(field) = Field::new(grid, clearance) else {
        // Not this grid's clearance map: the full scan's summary.
        return summarize(&scan(grid, clearance, pose, c, rng), c.max_range);
    };
    let res = field.resolution();
    let inv_res = 1.0 / res;
    let origin = pose.translation.vector;
    let margin = 2.0 * NOISE_BOUND_SIGMAS * c.noise_std.abs();
    // Beam directions by rotating the first one: one sin/cos pair per scan instead of one
    // per beam.
    let step = std::f64::consts::TAU / n as f64;
    let first = pose.rotation.angle() - std::f64::consts::PI + 0.5 * step;
    let (s0, c0) = first.sin_cos();
    let (ss, cs) = step.sin_cos();
    let mut dir = Vector2::new(c0, s0);
    let mut stack = [(0f64, Vector2::zeros()); STACK_BEAMS];
    let mut heap = Vec::new();
    let mut beam = 0;
    for (sector, slot) in out.ranges_mm.iter_mut().enumerate() {
        // Beams i with i * 16 / n == sector.
        let end = ((sector + 1) * n).div_ceil(LIDAR_SECTORS).min(n);
        let count = end.saturating_sub(beam);
        let beams: &mut [(f64, Vector2<f64>)] = if count <= STACK_BEAMS {
            &mut stack[..count]
        } else {
            heap.resize(count, (0.0, Vector2::zeros()));
            &mut heap[..]
        };
        for b in beams.iter_mut() {
            b.1 = dir;
            dir = Vector2::new(cs * dir.x - ss * dir.y, ss * dir.x + cs * dir.y);
        }
        // Every SPARSE-th beam first: the sector's nearest return is then roughly known, and
        // the others stop where they could no longer beat it. LANES rays at a time, advanced
        // in turn.
        let mut nearest = c.max_range;
        for pass in 0..2 {
            let mut todo = (0..beams.len()).filter(|i| (i % SPARSE == 0) == (pass == 0));
            loop {
                let mut lanes: [Option<(usize, Ray)>; LANES] = [const { None }; LANES];
                for lane in lanes.iter_mut() {
                    *lane = todo
                        .next()
                        .map(|i| (i, Ray::new(&field, origin, beams[i].1)));
                }
                if lanes[0].is_none() {
                    break;
                }
                let mut active = lanes.iter().filter(|l| l.is_some()).count();
                while active > 0 {
                    for lane in lanes.iter_mut() {
                        let Some((i, ray)) = lane else { continue };
                        let limit = c.max_range.min(nearest + margin);
                        if let Some(t) = ray.advance(&field, limit * inv_res) {
                            let r = t * res;
                            beams[*i].0 = if r < limit {
                                nearest = nearest.min(r);
                                r
                            } else {
                                f64::INFINITY
                            };
                            *lane = None;
                            active -= 1;
                        }
                    }
                }
            }
        }
        let ranges = beams.iter().map(|b| b.0);
        beam = end;
        let mut noisy_nearest = f64::INFINITY;
        for r in ranges.filter(|&r| r <= nearest + margin) {
            let noisy = (r + c.noise_std * gaussian(rng)).clamp(0.0, c.max_range);
            if noisy < c.max_range {
                noisy_nearest = noisy_nearest.min(noisy);
            }
        }
        if noisy_nearest.is_finite() {
            *slot = (noisy_nearest * 1000.0)
                .round()
                .clamp(0.0, f64::from(LIDAR_NO_RETURN - 1)) as u16;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world(seed: u64) -> (Grid, Vec<f32>) {
        let g = crate::world::generate::generate(seed, &Default::default());
        let clearance = crate::world::clearance::distance_transform(&g);
        (g, clearance)
    }

    fn free_pose(g: &Grid, rng: &mut Rng) -> Isometry2<f64> {
        loop {
            let p = Vector2::new(
                f64::from(rng.unit()) * g.width() as f64 * g.resolution(),
                f64::from(rng.unit()) * g.height() as f64 * g.resolution(),
            );
            if !g.disc_hits(p, 0.2) {
                return Isometry2::new(p, f64::from(rng.uniform()) * std::f64::consts::PI);
            }
        }
    }

    #[test]
    fn without_noise_it_is_the_full_scans_summary() {
        let c = LidarConfig {
            noise_std: 0.0,
            ..LidarConfig::default()
        };
        for seed in 0..4 {
            let (g, clearance) = world(seed);
            let mut rng = Rng::new(seed);
            for _ in 0..100 {
                let pose = free_pose(&g, &mut rng);
                let full = summarize(&scan(&g, &clearance, &pose, &c, &mut rng), c.max_range);
                let direct = scan_summary(&g, &clearance, &pose, &c, &mut rng);
                for (s, (a, b)) in full.ranges_mm.iter().zip(&direct.ranges_mm).enumerate() {
                    // The fan's directions are rotated, not recomputed: equal up to rounding.
                    assert!(
                        a.abs_diff(*b) <= 1,
                        "seed {seed} {pose:?} sector {s}: {a} vs {b}"
                    );
                }
            }
        }
    }

    #[test]
    fn with_noise_sector_means_match_the_full_scan() {
        // The same pose scanned many times both ways: per sector, the mean and the spread of
        // the nearest noisy return agree (the two differ in which draws they make, not in
        // the distribution).
        let c = LidarConfig {
            noise_std: 0.02,
            ..LidarConfig::default()
        };
        let (g, clearance) = world(1);
        let pose = free_pose(&g, &mut Rng::new(7));
        let mut rng = Rng::new(3);
        let trials = 400;
        let mut full = [0f64; LIDAR_SECTORS];
        let mut direct = [0f64; LIDAR_SECTORS];
        for _ in 0..trials {
            let f = summarize(&scan(&g, &clearance, &pose, &c, &mut rng), c.max_range);
            let d = scan_summary(&g, &clearance, &pose, &c, &mut rng);
            for s in 0..LIDAR_SECTORS {
                full[s] += f64::from(f.ranges_mm[s]) / trials as f64;
                direct[s] += f64::from(d.ranges_mm[s]) / trials as f64;
            }
        }
        for s in 0..LIDAR_SECTORS {
            // Standard error of a min of noisy returns is below sigma / sqrt(trials) = 1 mm.
            assert!(
                (full[s] - direct[s]).abs() < 4.0,
                "sector {s}: {} vs {}",
                full[s],
                direct[s]
            );
        }
    }

    #[test]
    fn any_beam_count_gives_the_full_scans_summary() {
        // Fewer beams than sectors leave sectors empty; many spill off the stack.
        let (g, clearance) = world(0);
        let mut rng = Rng::new(0);
        let pose = free_pose(&g, &mut Rng::new(1));
        for beams in [0, 1, 7, 16, 17, 5000] {
            let c = LidarConfig {
                beams,
                noise_std: 0.0,
                ..LidarConfig::default()
            };
            let full = summarize(&scan(&g, &clearance, &pose, &c, &mut rng), c.max_range);
            let direct = scan_summary(&g, &clearance, &pose, &c, &mut rng);
            for (a, b) in full.ranges_mm.iter().zip(&direct.ranges_mm) {
                assert!(a.abs_diff(*b) <= 1, "{beams} beams: {full:?} vs {direct:?}");
            }
        }
    }
}
