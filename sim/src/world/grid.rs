//! The occupancy grid: square cells, y up, `origin` the world position of cell (0, 0)'s lower
//! left corner (the ROS `map_server` convention). Anything outside the grid is occupied.

use nalgebra::Vector2;

#[derive(Clone, Debug, PartialEq)]
pub struct Grid {
    width: usize,
    height: usize,
    resolution: f64,
    origin: Vector2<f64>,
    occupied: Vec<bool>,
}

/// A cell index, signed so neighbours of edge cells can be asked about.
pub type Cell = (isize, isize);

impl Grid {
    /// An all-free grid.
    pub fn new(width: usize, height: usize, resolution: f64, origin: Vector2<f64>) -> Self {
        Grid {
            width,
            height,
            resolution,
            origin,
            occupied: vec![false; width * height],
        }
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    pub fn resolution(&self) -> f64 {
        self.resolution
    }

    pub fn origin(&self) -> Vector2<f64> {
        self.origin
    }

    fn index(&self, (x, y): Cell) -> Option<usize> {
        let (x, y) = (usize::try_from(x).ok()?, usize::try_from(y).ok()?);
        (x < self.width && y < self.height).then(|| y * self.width + x)
    }

    pub fn is_occupied(&self, c: Cell) -> bool {
        self.index(c).is_none_or(|i| self.occupied[i])
    }

    pub fn set(&mut self, c: Cell, occupied: bool) {
        if let Some(i) = self.index(c) {
            self.occupied[i] = occupied;
        }
    }

    /// Marks the cells whose centres lie in the axis-aligned box `[x0, x1] x [y0, y1]` (m).
    pub fn fill_box(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, occupied: bool) {
        let (a, b) = (
            self.cell_of(Vector2::new(x0, y0)),
            self.cell_of(Vector2::new(x1, y1)),
        );
        for y in a.1.min(b.1)..=a.1.max(b.1) {
            for x in a.0.min(b.0)..=a.0.max(b.0) {
                let c = self.center((x, y));
                if c.x >= x0.min(x1) && c.x <= x0.max(x1) && c.y >= y0.min(y1) && c.y <= y0.max(y1)
                {
                    self.set((x, y), occupied);
                }
            }
        }
    }

    /// The cell holding world point `p`.
    pub fn cell_of(&self, p: Vector2<f64>) -> Cell {
        let q = (p - self.origin) / self.resolution;
        (q.x.floor() as isize, q.y.floor() as isize)
    }

    pub fn center(&self, (x, y): Cell) -> Vector2<f64> {
        self.origin + Vector2::new(x as f64 + 0.5, y as f64 + 0.5) * self.resolution
    }

    pub fn cells(&self) -> impl Iterator<Item = Cell> + '_ {
        (0..self.height as isize).flat_map(move |y| (0..self.width as isize).map(move |x| (x, y)))
    }

    pub fn occupied_count(&self) -> usize {
        self.occupied.iter().filter(|&&o| o).count()
    }

    /// Distance from `p` to the nearest point of cell `c`'s square (0 inside it).
    pub fn distance_to_cell(&self, p: Vector2<f64>, (x, y): Cell) -> f64 {
        let lo = self.origin + Vector2::new(x as f64, y as f64) * self.resolution;
        let hi = lo + Vector2::repeat(self.resolution);
        let dx = (lo.x - p.x).max(0.0).max(p.x - hi.x);
        let dy = (lo.y - p.y).max(0.0).max(p.y - hi.y);
        dx.hypot(dy)
    }

    /// Whether a disc of `radius` at `p` overlaps any occupied cell (or leaves the grid).
    pub fn disc_hits(&self, p: Vector2<f64>, radius: f64) -> bool {
        let a = self.cell_of(p - Vector2::repeat(radius));
        let b = self.cell_of(p + Vector2::repeat(radius));
        (a.1..=b.1).any(|y| {
            (a.0..=b.0)
                .any(|x| self.is_occupied((x, y)) && self.distance_to_cell(p, (x, y)) < radius)
        })
    }

    /// The configuration space of a disc of `radius`: a cell is blocked when a disc centred
    /// anywhere in it could touch an occupied cell, so a path through free cells of the
    /// result keeps the whole disc clear (conservative by up to half a cell diagonal).
    pub fn inflate(&self, radius: f64) -> Grid {
        let reach = (radius / self.resolution).ceil() as isize + 1;
        let half_diag = self.resolution * std::f64::consts::FRAC_1_SQRT_2;
        let mut kernel = Vec::new();
        for dy in -reach..=reach {
            for dx in -reach..=reach {
                // Gap between the two squares along each axis, in cells.
                let gx = (dx.abs() - 1).max(0) as f64;
                let gy = (dy.abs() - 1).max(0) as f64;
                if gx.hypot(gy) * self.resolution < radius + half_diag {
                    kernel.push((dx, dy));
                }
            }
        }
        let mut out = self.clone();
        // The outside is occupied too: a ring of `reach` cells around the grid.
        let (w, h) = (self.width as isize, self.height as isize);
        let ring = (-reach..h + reach).flat_map(move |y| {
            (-reach..w + reach)
                .filter(move |&x| x < 0 || y < 0 || x >= w || y >= h)
                .map(move |x| (x, y))
        });
        let sources: Vec<Cell> = self
            .cells()
            .filter(|&c| self.is_occupied(c))
            .chain(ring)
            .collect();
        for c in sources {
            for &(dx, dy) in &kernel {
                out.set((c.0 + dx, c.1 + dy), true);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inflation_keeps_a_disc_clear_of_every_free_cell() {
        let mut g = Grid::new(40, 40, 0.05, Vector2::new(-1.0, -1.0));
        g.fill_box(-0.2, -0.2, 0.2, 0.1, true);
        g.set((3, 30), true);
        let inflated = g.inflate(0.25);
        for c in inflated.cells().filter(|&c| !inflated.is_occupied(c)) {
            let centre = inflated.center(c);
            let h = g.resolution() / 2.0;
            for corner in [
                Vector2::new(-h, -h),
                Vector2::new(h, -h),
                Vector2::new(-h, h),
                Vector2::new(h, h),
            ] {
                assert!(!g.disc_hits(centre + corner, 0.25), "{c:?}");
            }
        }
        assert!(inflated.occupied_count() > g.occupied_count());
        assert!(g.is_occupied((-1, 0)) && g.is_occupied((40, 0)));
    }
}
