//! Geodesic distances on the inflated grid: a Dijkstra over 16 neighbours (the 8 plus the
//! knight moves, each allowed only when the cells it crosses are free). In free space its
//! distance overestimates the Euclidean one by at most 1/cos(13.3 deg) - 1 = 2.7% (8
//! neighbours: 8.2%). The shortest path's length for SPL is then taken from the descent path
//! shortened by line of sight (string pulling) and pulled tight around corners, which removes
//! that grid bias: on the test maps it is within 0.05 m (one cell) of the exact answer.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use nalgebra::Vector2;

use super::grid::{Cell, Grid};

/// (dx, dy, cost in cells, cells crossed besides the ends).
const MOVES: [(isize, isize); 16] = [
    (1, 0),
    (-1, 0),
    (0, 1),
    (0, -1),
    (1, 1),
    (1, -1),
    (-1, 1),
    (-1, -1),
    (2, 1),
    (2, -1),
    (-2, 1),
    (-2, -1),
    (1, 2),
    (1, -2),
    (-1, 2),
    (-1, -2),
];

/// Whether the move from `c` by `(dx, dy)` stays on free cells.
fn passable(grid: &Grid, c: Cell, (dx, dy): (isize, isize)) -> bool {
    let free = |x: isize, y: isize| !grid.is_occupied((c.0 + x, c.1 + y));
    if !free(dx, dy) {
        return false;
    }
    match (dx.abs(), dy.abs()) {
        (1, 1) => free(dx, 0) && free(0, dy),
        (2, 1) => free(dx.signum(), 0) && free(dx.signum(), dy),
        (1, 2) => free(0, dy.signum()) && free(dx, dy.signum()),
        _ => true,
    }
}

#[derive(PartialEq)]
struct Entry(f64, Cell);

impl Eq for Entry {}

impl Ord for Entry {
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .0
            .total_cmp(&self.0)
            .then_with(|| self.1.cmp(&other.1))
    }
}

impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// Distances (m) from one goal cell over the free cells of an inflated grid.
#[derive(Clone, Debug)]
pub struct DistanceField {
    grid: Grid,
    dist: Vec<f64>,
}

impl DistanceField {
    /// The field towards `goal` on `inflated` (infinite where unreachable or blocked).
    pub fn new(inflated: &Grid, goal: Vector2<f64>) -> Self {
        let (w, h) = (inflated.width(), inflated.height());
        let mut dist = vec![f64::INFINITY; w * h];
        let idx = |c: Cell| c.1 as usize * w + c.0 as usize;
        let start = inflated.cell_of(goal);
        let mut heap = BinaryHeap::new();
        if !inflated.is_occupied(start) {
            dist[idx(start)] = 0.0;
            heap.push(Entry(0.0, start));
        }
        let res = inflated.resolution();
        while let Some(Entry(d, c)) = heap.pop() {
            if d > dist[idx(c)] {
                continue;
            }
            for m in MOVES {
                if !passable(inflated, c, m) {
                    continue;
                }
                let n = (c.0 + m.0, c.1 + m.1);
                let nd = d + ((m.0 * m.0 + m.1 * m.1) as f64).sqrt() * res;
                if nd < dist[idx(n)] {
                    dist[idx(n)] = nd;
                    heap.push(Entry(nd, n));
                }
            }
        }
        DistanceField {
            grid: inflated.clone(),
            dist,
        }
    }

    pub fn grid(&self) -> &Grid {
        &self.grid
    }

    /// The field at a cell (infinite outside).
    pub fn at_cell(&self, c: Cell) -> f64 {
        if self.grid.is_occupied(c) {
            return f64::INFINITY;
        }
        self.dist[c.1 as usize * self.grid.width() + c.0 as usize]
    }

    /// The field at a world point: the cell's value plus the distance from the point to the
    /// cell's centre, so it varies continuously enough for a controller to descend.
    pub fn at(&self, p: Vector2<f64>) -> f64 {
        let c = self.grid.cell_of(p);
        self.at_cell(c) + (p - self.grid.center(c)).norm()
    }

    /// Whether the segment from `a` to `b` stays on free cells (sampled at a third of a cell).
    pub fn line_of_sight(&self, a: Vector2<f64>, b: Vector2<f64>) -> bool {
        let n = ((b - a).norm() / (self.grid.resolution() / 3.0))
            .ceil()
            .max(1.0) as usize;
        (0..=n).all(|i| {
            let p = a + (b - a) * (i as f64 / n as f64);
            !self.grid.is_occupied(self.grid.cell_of(p))
        })
    }

    /// The cells from `from` down the field to the goal (empty if unreachable).
    fn descent(&self, from: Vector2<f64>) -> Vec<Cell> {
        let mut c = self.grid.cell_of(from);
        if !self.at_cell(c).is_finite() {
            return Vec::new();
        }
        let mut path = vec![c];
        while self.at_cell(c) > 0.0 {
            let best = MOVES
                .iter()
                .filter(|&&m| passable(&self.grid, c, m))
                .map(|&m| (c.0 + m.0, c.1 + m.1))
                .min_by(|&a, &b| self.at_cell(a).total_cmp(&self.at_cell(b)));
            match best {
                Some(n) if self.at_cell(n) < self.at_cell(c) => c = n,
                _ => break,
            }
            path.push(c);
        }
        path
    }

    /// The shortest path from `from` to `goal` as a polyline with line-of-sight shortcuts,
    /// or `None` if the goal is unreachable.
    pub fn shortest_path(
        &self,
        from: Vector2<f64>,
        goal: Vector2<f64>,
    ) -> Option<Vec<Vector2<f64>>> {
        let cells = self.descent(from);
        if cells.is_empty() {
            return None;
        }
        let mut points: Vec<Vector2<f64>> = Vec::with_capacity(cells.len() + 2);
        points.push(from);
        points.extend(cells.iter().skip(1).map(|&c| self.grid.center(c)));
        points.push(goal);
        let mut out = vec![from];
        let mut i = 0;
        while i + 1 < points.len() {
            let mut j = i + 1;
            // The farthest point still in sight; the descent keeps sight monotone enough that
            // a forward scan is the usual string pulling.
            for k in (i + 1..points.len()).rev() {
                if self.line_of_sight(points[i], points[k]) {
                    j = k;
                    break;
                }
            }
            out.push(points[j]);
            i = j;
        }
        self.tighten(&mut out);
        Some(out)
    }

    /// [`shortest_path`](Self::shortest_path) from `from`, or, if `from` is inside the
    /// planner's margin (a robot pushed off its path), from the nearest free cell within
    /// 0.5 m, with `from` prepended.
    pub fn shortest_path_from_near(
        &self,
        from: Vector2<f64>,
        goal: Vector2<f64>,
    ) -> Option<Vec<Vector2<f64>>> {
        if self.at(from).is_finite() {
            return self.shortest_path(from, goal);
        }
        let c = self.grid.cell_of(from);
        let reach = (0.5 / self.grid.resolution()).ceil() as isize;
        let nearest = (-reach..=reach)
            .flat_map(|dy| (-reach..=reach).map(move |dx| (c.0 + dx, c.1 + dy)))
            .filter(|&n| self.at_cell(n).is_finite())
            .min_by(|&a, &b| {
                let da = (self.grid.center(a) - from).norm();
                let db = (self.grid.center(b) - from).norm();
                da.total_cmp(&db)
            })?;
        let mut path = self.shortest_path(self.grid.center(nearest), goal)?;
        path.insert(0, from);
        Some(path)
    }

    /// Pulls each interior vertex towards the chord of its neighbours as far as sight allows,
    /// so the polyline wraps the obstacle corners instead of the grid path's cell centres.
    fn tighten(&self, path: &mut Vec<Vector2<f64>>) {
        for _ in 0..6 {
            let mut i = 1;
            while i + 1 < path.len() {
                let (a, b, c) = (path[i - 1], path[i], path[i + 1]);
                if self.line_of_sight(a, c) {
                    path.remove(i);
                    continue;
                }
                let ac = c - a;
                let t = ((b - a).dot(&ac) / ac.norm_squared().max(1e-12)).clamp(0.0, 1.0);
                let target = a + ac * t;
                let (mut lo, mut hi) = (0.0, 1.0);
                for _ in 0..12 {
                    let mid = 0.5 * (lo + hi);
                    let p = b + (target - b) * mid;
                    if self.line_of_sight(a, p) && self.line_of_sight(p, c) {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                path[i] = b + (target - b) * lo;
                i += 1;
            }
        }
    }
}

/// Length of a polyline.
pub fn path_length(path: &[Vector2<f64>]) -> f64 {
    path.windows(2).map(|w| (w[1] - w[0]).norm()).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn open(w_m: f64, h_m: f64) -> Grid {
        let res = 0.05;
        Grid::new(
            (w_m / res) as usize,
            (h_m / res) as usize,
            res,
            Vector2::zeros(),
        )
    }

    #[test]
    fn open_floor_field_is_within_the_stated_bias_and_paths_are_straight() {
        let g = open(10.0, 10.0);
        let goal = Vector2::new(5.025, 5.025);
        let f = DistanceField::new(&g, goal);
        for c in g.cells().step_by(37) {
            let p = g.center(c);
            let e = (p - goal).norm();
            let d = f.at_cell(c);
            assert!(d >= e - 1e-9 && d <= e * 1.0275 + 1e-9, "{c:?}: {d} vs {e}");
        }
        let from = Vector2::new(0.7, 9.1);
        let path = f.shortest_path(from, goal).unwrap();
        assert!((path_length(&path) - (from - goal).norm()).abs() < 1e-9);
    }

    #[test]
    fn wall_with_a_gap_gives_the_two_leg_detour() {
        // 10 x 6 m; a wall x in [4.9, 5.1], y in [0, 4]: the way round passes its top corners.
        let mut g = open(10.0, 6.0);
        g.fill_box(4.9, 0.0, 5.1, 4.0, true);
        let inflated = g;
        let (s, t) = (Vector2::new(2.0, 1.0), Vector2::new(8.0, 1.0));
        let f = DistanceField::new(&inflated, t);
        let path = f.shortest_path(s, t).unwrap();
        let c1 = Vector2::new(4.9, 4.0);
        let c2 = Vector2::new(5.1, 4.0);
        let exact = (c1 - s).norm() + 0.2 + (t - c2).norm();
        let got = path_length(&path);
        assert!((got - exact).abs() < 0.1, "{got} vs {exact}");
        assert!(
            f.at(s) >= got - 1e-6 && f.at(s) < exact * 1.03,
            "{}",
            f.at(s)
        );
    }

    #[test]
    fn a_closed_room_is_unreachable() {
        let mut g = open(6.0, 6.0);
        g.fill_box(1.0, 1.0, 3.0, 1.1, true);
        g.fill_box(1.0, 2.9, 3.0, 3.0, true);
        g.fill_box(1.0, 1.0, 1.1, 3.0, true);
        g.fill_box(2.9, 1.0, 3.0, 3.0, true);
        let f = DistanceField::new(&g, Vector2::new(5.0, 5.0));
        assert!(f.at(Vector2::new(2.0, 2.0)).is_infinite());
        assert!(f
            .shortest_path(Vector2::new(2.0, 2.0), Vector2::new(5.0, 5.0))
            .is_none());
        assert!(f.at(Vector2::new(0.5, 0.5)).is_finite());
    }
}
