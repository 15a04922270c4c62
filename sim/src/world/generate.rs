//! Seeded procedural floor plans: a building split recursively into rooms (binary space
//! partition), each split a wall with a door or a corridor between two walls with doors,
//! some large parts left as open halls with pillars, and clutter (boxes) in the rooms, kept
//! off the walls so it never closes a door. The same seed gives the same map.

use nalgebra::Vector2;
use seeded::Rng;

use super::grid::Grid;

#[derive(Clone, Copy, Debug)]
pub struct GeneratorConfig {
    pub resolution: f64,
    /// Building size range (m).
    pub min_size: f64,
    pub max_size: f64,
    pub wall: f64,
    pub door: f64,
    pub corridor: f64,
    /// Rooms are not split below this side (m).
    pub min_room: f64,
}

impl Default for GeneratorConfig {
    fn default() -> Self {
        GeneratorConfig {
            resolution: 0.05,
            min_size: 12.0,
            max_size: 20.0,
            wall: 0.1,
            door: 1.0,
            corridor: 1.4,
            min_room: 3.0,
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct Rect {
    x0: f64,
    y0: f64,
    x1: f64,
    y1: f64,
}

impl Rect {
    fn w(&self) -> f64 {
        self.x1 - self.x0
    }
    fn h(&self) -> f64 {
        self.y1 - self.y0
    }
}

struct Builder<'a> {
    grid: Grid,
    rng: &'a mut Rng,
    c: GeneratorConfig,
}

impl Builder<'_> {
    fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + f64::from(self.rng.unit()) * (hi - lo)
    }

    /// A wall across `r` at `at` (vertical if `vertical`), with one door, two if it is long.
    fn wall(&mut self, r: Rect, vertical: bool, at: f64) {
        let t = self.c.wall / 2.0;
        let (lo, hi) = if vertical { (r.y0, r.y1) } else { (r.x0, r.x1) };
        let doors = if hi - lo > 8.0 { 2 } else { 1 };
        let mut gaps = Vec::new();
        for k in 0..doors {
            let span = (hi - lo) / doors as f64;
            let a = lo + span * k as f64 + 0.3;
            let b = lo + span * (k + 1) as f64 - 0.3 - self.c.door;
            let d = self.uniform(a, b.max(a));
            gaps.push((d, d + self.c.door));
        }
        let mut start = lo;
        for (g0, g1) in gaps.into_iter().chain([(hi, hi)]) {
            if vertical {
                self.grid.fill_box(at - t, start, at + t, g0, true);
            } else {
                self.grid.fill_box(start, at - t, g0, at + t, true);
            }
            start = g1;
        }
    }

    fn split(&mut self, r: Rect, depth: u32) {
        let vertical = r.w() >= r.h();
        let side = if vertical { r.w() } else { r.h() };
        let hall = depth >= 1 && side > 6.0 && self.rng.chance(0.15);
        if side < 2.0 * self.c.min_room || hall {
            self.furnish(r, hall);
            return;
        }
        let (lo, hi) = if vertical { (r.x0, r.x1) } else { (r.y0, r.y1) };
        let corridor = side > 2.0 * self.c.min_room + self.c.corridor + 1.0 && self.rng.chance(0.3);
        let width = if corridor { self.c.corridor } else { 0.0 };
        let at = self.uniform(lo + self.c.min_room, hi - self.c.min_room - width);
        self.wall(r, vertical, at);
        if corridor {
            self.wall(r, vertical, at + width);
        }
        let (a, b) = if vertical {
            (
                Rect { x1: at, ..r },
                Rect {
                    x0: at + width,
                    ..r
                },
            )
        } else {
            (
                Rect { y1: at, ..r },
                Rect {
                    y0: at + width,
                    ..r
                },
            )
        };
        self.split(a, depth + 1);
        self.split(b, depth + 1);
    }

    /// Clutter in a room, pillars in a hall, all at least 0.8 m from the room's walls.
    fn furnish(&mut self, r: Rect, hall: bool) {
        let m = 0.8;
        if r.w() < 2.0 * m + 0.5 || r.h() < 2.0 * m + 0.5 {
            return;
        }
        let n = if hall {
            self.rng.below(4) + 2
        } else {
            self.rng.below(3)
        };
        for _ in 0..n {
            let (sx, sy) = if hall {
                (0.4, 0.4)
            } else {
                (self.uniform(0.2, 0.7), self.uniform(0.2, 0.7))
            };
            let x = self.uniform(r.x0 + m, (r.x1 - m - sx).max(r.x0 + m));
            let y = self.uniform(r.y0 + m, (r.y1 - m - sy).max(r.y0 + m));
            self.grid.fill_box(x, y, x + sx, y + sy, true);
        }
    }
}

/// A floor plan from `seed`.
pub fn generate(seed: u64, c: &GeneratorConfig) -> Grid {
    let mut rng = Rng::new(seed ^ 0x6d61_7073);
    let w = c.min_size + f64::from(rng.unit()) * (c.max_size - c.min_size);
    let h = c.min_size + f64::from(rng.unit()) * (c.max_size - c.min_size) * 0.75;
    let cells = |m: f64| (m / c.resolution).round() as usize + 2;
    let grid = Grid::new(cells(w), cells(h), c.resolution, Vector2::zeros());
    let mut b = Builder {
        grid,
        rng: &mut rng,
        c: *c,
    };
    // Outer walls one cell thick at the border; the interior spans [res, res + w].
    let r = c.resolution;
    let (gw, gh) = (b.grid.width() as f64 * r, b.grid.height() as f64 * r);
    b.grid.fill_box(0.0, 0.0, gw, r, true);
    b.grid.fill_box(0.0, gh - r, gw, gh, true);
    b.grid.fill_box(0.0, 0.0, r, gh, true);
    b.grid.fill_box(gw - r, 0.0, gw, gh, true);
    let inner = Rect {
        x0: r,
        y0: r,
        x1: gw - r,
        y1: gh - r,
    };
    b.split(inner, 0);
    b.grid
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_map_and_maps_differ_across_seeds() {
        let c = GeneratorConfig::default();
        let a = generate(7, &c);
        assert_eq!(a, generate(7, &c));
        assert_ne!(a, generate(8, &c));
        let occ = a.occupied_count() as f64 / (a.width() * a.height()) as f64;
        assert!((0.02..0.4).contains(&occ), "{occ}");
    }
}
