//! The 360-degree lidar at the robot's centre: one ray per beam cast through the true grid
//! (Amanatides-Woo cell walk), Gaussian range noise, and the 16-sector nearest-return summary
//! firmware-bridge's `Lidar` message carries to the supervisor's zones.

use firmware_bridge::wire::{LidarSummary, LIDAR_NO_RETURN, LIDAR_SECTORS};
use nalgebra::{Isometry2, Vector2};
use seeded::Rng;

use crate::config::LidarConfig;
use crate::noise::gaussian;
use crate::world::cell_walk::{CellWalk, Direction};
use crate::world::Grid;

/// Distance from `origin` along unit `dir` to the first occupied cell, up to `max`.
pub fn cast(grid: &Grid, origin: Vector2<f64>, dir: Vector2<f64>, max: f64) -> f64 {
    let Some(mut walk) = CellWalk::through(grid, origin, dir) else {
        return 0.0;
    };
    let res = grid.resolution();
    let limit = max / res;
    loop {
        let (t, _) = walk.advance();
        if t > limit {
            return max;
        }
        if grid.is_occupied(walk.cell) {
            return t * res;
        }
    }
}

/// `v.floor() as isize` without the libm call: x86-64's baseline has no SSE4.1 rounding
/// instruction, so `f64::floor` is a function call, and the ray walk takes two per step.
#[inline]
fn floor_cell(v: f64) -> isize {
    let i = v as isize;
    if (i as f64) > v {
        i - 1
    } else {
        i
    }
}

/// Leaps shorter than this (cells) are not worth leaving the cell walk for.
const MIN_LEAP: f64 = 1.5;

/// The clearance map as the ray walk reads it: in cells, zero exactly on occupied cells.
pub(crate) struct Field<'a> {
    clearance: &'a [f32],
    width: usize,
    height: usize,
    origin: Vector2<f64>,
    res: f64,
    inv_res: f64,
}

impl<'a> Field<'a> {
    /// `None` if `clearance` is not `grid`'s.
    pub(crate) fn new(grid: &Grid, clearance: &'a [f32]) -> Option<Self> {
        let (width, height) = (grid.width(), grid.height());
        (clearance.len() == width * height).then(|| Field {
            clearance,
            width,
            height,
            origin: grid.origin(),
            res: grid.resolution(),
            inv_res: 1.0 / grid.resolution(),
        })
    }

    pub(crate) fn resolution(&self) -> f64 {
        self.res
    }

    /// The cell's clearance in cells, or None outside the grid (which counts as occupied);
    /// a negative index wraps to a huge one, so one comparison per axis bounds it.
    #[inline]
    fn at(&self, x: isize, y: isize) -> Option<f64> {
        let (x, y) = (x as usize, y as usize);
        if x >= self.width || y >= self.height {
            return None;
        }
        Some(f64::from(self.clearance[y * self.width + x]) * self.inv_res)
    }
}

/// One ray's walk, in cell units, advanced a leap at a time so that a scan can interleave
/// several: each leap is a chain of dependent loads, and the core overlaps independent ones.
pub(crate) struct Ray {
    q: (f64, f64),
    direction: Direction,
    /// How far the ray is known to be free (cells).
    t: f64,
}

impl Ray {
    pub(crate) fn new(field: &Field<'_>, origin: Vector2<f64>, dir: Vector2<f64>) -> Self {
        let q = (origin - field.origin) * field.inv_res;
        Ray {
            q: (q.x, q.y),
            direction: Direction::new((dir.x, dir.y)),
            t: 0.0,
        }
    }

    /// One leap, or the cell walk up to the next leap. `Some(t)`: the ray entered an occupied
    /// cell at `t` (cells); `Some(infinity)`: no hit within `limit` (cells); `None`: not
    /// done yet.
    #[inline]
    pub(crate) fn advance(&mut self, f: &Field<'_>, limit: f64) -> Option<f64> {
        if self.t >= limit {
            return Some(f64::INFINITY);
        }
        let dir = self.direction.dir;
        let (px, py) = (self.q.0 + dir.0 * self.t, self.q.1 + dir.1 * self.t);
        let cell = (floor_cell(px), floor_cell(py));
        let c = match f.at(cell.0, cell.1) {
            Some(c) if c > 0.0 => c,
            _ => return Some(self.t),
        };
        // From p (within half a diagonal of its cell's centre) to any point of an occupied
        // cell (within half a diagonal of that centre): a leap this long cannot enter one.
        let safe = c - std::f64::consts::SQRT_2;
        if safe > MIN_LEAP {
            self.t += safe;
            return None;
        }
        // The cell walk from p until a hit, the limit, or room to leap again.
        let mut walk = self.direction.walk_from((px, py), cell).starting_at(self.t);
        loop {
            let (entered, _) = walk.advance();
            if entered > limit {
                return Some(f64::INFINITY);
            }
            match f.at(walk.cell.0, walk.cell.1) {
                Some(c) if c > 0.0 => {
                    if c - std::f64::consts::SQRT_2 > 2.0 * MIN_LEAP {
                        self.t = entered;
                        return None;
                    }
                }
                _ => return Some(entered),
            }
        }
    }
}

/// [`cast`] leaping through free space by the clearance map (`world::clearance`, zero exactly
/// on occupied cells), walking cell by cell only within a few cells of an obstacle: the same
/// ranges (any leap is conservative, so the first occupied cell on the ray is the one the
/// plain walk finds), at a fraction of the cost. All in cell units, one division per ray.
pub fn cast_with_clearance(
    grid: &Grid,
    clearance: &[f32],
    origin: Vector2<f64>,
    dir: Vector2<f64>,
    max: f64,
) -> f64 {
    let Some(field) = Field::new(grid, clearance) else {
        return cast(grid, origin, dir, max);
    };
    let limit = max * field.inv_res;
    let mut ray = Ray::new(&field, origin, dir);
    loop {
        if let Some(t) = ray.advance(&field, limit) {
            return if t.is_finite() { t * field.res } else { max };
        }
    }
}

/// One scan: `beams` ranges, beam `i` at angle `-pi + (i + 0.5) * 2pi / beams` in the robot
/// frame (x forward, y left), `max_range` for no return.
pub fn scan(
    grid: &Grid,
    clearance: &[f32],
    pose: &Isometry2<f64>,
    c: &LidarConfig,
    rng: &mut Rng,
) -> Vec<f64> {
    let origin = pose.translation.vector;
    let heading = pose.rotation.angle();
    (0..c.beams)
        .map(|i| {
            let a =
                -std::f64::consts::PI + (i as f64 + 0.5) * std::f64::consts::TAU / c.beams as f64;
            let dir = Vector2::new((heading + a).cos(), (heading + a).sin());
            let r = cast_with_clearance(grid, clearance, origin, dir, c.max_range);
            if r >= c.max_range {
                r
            } else {
                (r + c.noise_std * gaussian(rng)).clamp(0.0, c.max_range)
            }
        })
        .collect()
}

/// The nearest return per sector, in millimetres, for the supervisor.
pub fn summarize(ranges: &[f64], max_range: f64) -> LidarSummary {
    let mut out = LidarSummary {
        ranges_mm: [LIDAR_NO_RETURN; LIDAR_SECTORS],
    };
    let n = ranges.len().max(1);
    for (i, &r) in ranges.iter().enumerate() {
        if r >= max_range {
            continue;
        }
        let sector = i * LIDAR_SECTORS / n;
        let mm = (r * 1000.0)
            .round()
            .clamp(0.0, f64::from(LIDAR_NO_RETURN - 1)) as u16;
        let slot = &mut out.ranges_mm[sector];
        *slot = (*slot).min(mm);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_to_a_wall_are_the_geometry() {
        let mut g = Grid::new(100, 100, 0.05, Vector2::zeros());
        g.fill_box(4.0, 0.0, 5.0, 5.0, true); // a wall from x = 4
        let p = Vector2::new(1.0, 2.5);
        let ahead = cast(&g, p, Vector2::new(1.0, 0.0), 8.0);
        assert!((ahead - 3.0).abs() < 0.051, "{ahead}");
        let diag = cast(
            &g,
            Vector2::new(1.0, 1.0),
            Vector2::new(1.0, 1.0).normalize(),
            8.0,
        );
        assert!((diag - 3.0 * 2f64.sqrt()).abs() < 0.08, "{diag}");
        // Behind: the map's edge (outside is occupied) at x = 0.
        let back = cast(&g, p, Vector2::new(-1.0, 0.0), 8.0);
        assert!((back - 1.0).abs() < 1e-9, "{back}");
    }

    #[test]
    fn leaping_gives_the_cell_walk_ranges() {
        let g = crate::world::generate::generate(4, &Default::default());
        let clearance = crate::world::clearance::distance_transform(&g);
        let mut rng = Rng::new(2);
        for _ in 0..2000 {
            let p = Vector2::new(
                f64::from(rng.unit()) * g.width() as f64 * 0.05,
                f64::from(rng.unit()) * g.height() as f64 * 0.05,
            );
            let a = f64::from(rng.uniform()) * std::f64::consts::PI;
            let d = Vector2::new(a.cos(), a.sin());
            let slow = cast(&g, p, d, 8.0);
            let fast = cast_with_clearance(&g, &clearance, p, d, 8.0);
            assert!((slow - fast).abs() < 1e-9, "{p:?} {a}: {slow} vs {fast}");
        }
    }

    #[test]
    fn summary_sectors_follow_the_bridge_convention() {
        let mut g = Grid::new(200, 200, 0.05, Vector2::new(-5.0, -5.0));
        g.fill_box(1.0, -0.2, 1.1, 0.2, true); // a post 1 m ahead
        let c = LidarConfig {
            noise_std: 0.0,
            ..LidarConfig::default()
        };
        let mut rng = Rng::new(1);
        let clearance = crate::world::clearance::distance_transform(&g);
        let ranges = scan(&g, &clearance, &Isometry2::identity(), &c, &mut rng);
        let s = summarize(&ranges, c.max_range);
        // Straight ahead is angle 0: the start of sector 8 (sector i spans -pi + i * pi/8).
        assert!(
            (s.ranges_mm[8] as i32 - 1000).abs() <= 5,
            "{:?}",
            s.ranges_mm
        );
        assert!((s.ranges_mm[7] as i32 - 1000).abs() <= 5);
        // Behind, the map edge 5 m away.
        assert!(
            (s.ranges_mm[0] as i32 - 5000).abs() <= 60,
            "{:?}",
            s.ranges_mm
        );
    }
}
