//! Amanatides and Woo's grid traversal ("A Fast Voxel Traversal Algorithm for Ray Tracing",
//! 1987): the cells a ray enters, in order, with the ray's parameter where it enters each.
//! The lidar (cell by cell, and between the clearance map's leaps) and the camera's wall
//! raycast all walk with it. Everything is in cell units.

use nalgebra::Vector2;

use super::Grid;

/// What a walk needs of a ray's direction, worked out once per ray: the unit direction, the
/// step per axis, and how far along the ray one cell is per axis.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Direction {
    pub(crate) dir: (f64, f64),
    step: (isize, isize),
    t_delta: (f64, f64),
}

impl Direction {
    /// `dir` a unit vector. Along an axis it does not move on (a zero component) the next
    /// boundary is at infinity, so that axis is never stepped and its sign does not matter.
    pub(crate) fn new(dir: (f64, f64)) -> Self {
        Direction {
            dir,
            step: (
                if dir.0 > 0.0 { 1 } else { -1 },
                if dir.1 > 0.0 { 1 } else { -1 },
            ),
            t_delta: (1.0 / dir.0.abs(), 1.0 / dir.1.abs()),
        }
    }

    /// The walk from point `p` in `cell` (the cell `p` is in), the ray's parameter 0 at `p`.
    #[inline]
    pub(crate) fn walk_from(&self, p: (f64, f64), cell: (isize, isize)) -> CellWalk {
        let boundary = |p: f64, c: isize, d: f64| {
            if d > 0.0 {
                (c as f64 + 1.0 - p) / d
            } else if d < 0.0 {
                (c as f64 - p) / d
            } else {
                f64::INFINITY
            }
        };
        CellWalk {
            cell,
            step: self.step,
            t_delta: self.t_delta,
            t_max: (
                boundary(p.0, cell.0, self.dir.0),
                boundary(p.1, cell.1, self.dir.1),
            ),
        }
    }
}

/// A ray's walk through the grid, one cell at a time.
#[derive(Clone, Copy, Debug)]
pub(crate) struct CellWalk {
    /// The cell the ray is in.
    pub(crate) cell: (isize, isize),
    step: (isize, isize),
    t_delta: (f64, f64),
    /// The ray's parameter at the next x and the next y boundary.
    t_max: (f64, f64),
}

impl CellWalk {
    /// The walk of the ray from `origin` (metres) along unit `dir` through `grid`, or `None`
    /// when `origin` is in an occupied cell (the ray hits at once).
    pub(crate) fn through(grid: &Grid, origin: Vector2<f64>, dir: Vector2<f64>) -> Option<Self> {
        let q = (origin - grid.origin()) / grid.resolution();
        let cell = (q.x.floor() as isize, q.y.floor() as isize);
        if grid.is_occupied(cell) {
            return None;
        }
        Some(Direction::new((dir.x, dir.y)).walk_from((q.x, q.y), cell))
    }

    /// The same walk with the ray's parameter `t0` at its start: for a walk resumed part-way
    /// along a ray.
    #[inline]
    pub(crate) fn starting_at(mut self, t0: f64) -> Self {
        self.t_max = (t0 + self.t_max.0, t0 + self.t_max.1);
        self
    }

    /// Enters the next cell: the ray's parameter there, and whether it crossed an x boundary
    /// (a face that runs along y).
    #[inline]
    pub(crate) fn advance(&mut self) -> (f64, bool) {
        if self.t_max.0 < self.t_max.1 {
            self.cell.0 += self.step.0;
            let t = self.t_max.0;
            self.t_max.0 += self.t_delta.0;
            (t, true)
        } else {
            self.cell.1 += self.step.1;
            let t = self.t_max.1;
            self.t_max.1 += self.t_delta.1;
            (t, false)
        }
    }
}
