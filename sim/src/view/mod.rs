//! The egocentric RGB view: a pinhole camera at the robot's pose, level, rendered by casting
//! one ray per image column through the occupancy grid (the cell walk, noting which face it
//! enters by) to find the wall, and by projecting every other row onto the floor or the
//! ceiling plane. Walls stand on every occupied cell, as high as the ceiling. Only the RGB
//! path through a ViT needs it; the loop without `--encoder` never renders.

pub mod textures;

use image::RgbImage;
use nalgebra::{Isometry2, Vector2};

use crate::config::CameraConfig;
use crate::world::cell_walk::CellWalk;
use crate::world::Grid;
use textures::{Surface, Textures};

/// Rays stop here if the grid somehow has no wall (m).
const FAR: f64 = 100.0;

/// What one image column sees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Column {
    /// Angle of the column's ray from the optical axis (rad, positive to the left).
    pub angle: f64,
    /// Distance along the ray to the wall (m).
    pub distance: f64,
    /// That distance projected on the optical axis (m): what sets the wall's image height.
    pub depth: f64,
    /// The wall hit point and the coordinate along its face (m).
    pub hit: Vector2<f64>,
    pub along: f64,
}

/// The pinhole focal length in pixels.
pub fn focal_px(c: &CameraConfig) -> f64 {
    0.5 * f64::from(c.width) / (0.5 * c.hfov_deg.to_radians()).tan()
}

/// Angle from the optical axis of column `x`'s centre (positive to the left).
pub fn column_angle(c: &CameraConfig, x: u32) -> f64 {
    ((0.5 * f64::from(c.width) - (f64::from(x) + 0.5)) / focal_px(c)).atan()
}

/// The first occupied cell along the ray: distance, hit point, coordinate along the face.
fn cast_face(grid: &Grid, origin: Vector2<f64>, dir: Vector2<f64>) -> (f64, Vector2<f64>, f64) {
    let Some(mut walk) = CellWalk::through(grid, origin, dir) else {
        return (0.0, origin, 0.0);
    };
    let res = grid.resolution();
    let limit = FAR / res;
    loop {
        let (t, x_face) = walk.advance();
        if t.is_nan() || t > limit {
            return (FAR, origin + dir * FAR, 0.0);
        }
        if grid.is_occupied(walk.cell) {
            let hit = origin + dir * (t * res);
            // A face across x runs along y, and the other way round.
            let along = if x_face { hit.y } else { hit.x };
            return (t * res, hit, along);
        }
    }
}

/// The wall each column sees from `pose`.
pub fn columns(grid: &Grid, pose: &Isometry2<f64>, c: &CameraConfig) -> Vec<Column> {
    let origin = pose.translation.vector;
    let heading = pose.rotation.angle();
    (0..c.width)
        .map(|x| {
            let angle = column_angle(c, x);
            let a = heading + angle;
            let dir = Vector2::new(a.cos(), a.sin());
            let (distance, hit, along) = cast_face(grid, origin, dir);
            Column {
                angle,
                distance,
                depth: distance * angle.cos(),
                hit,
                along,
            }
        })
        .collect()
}

/// The view from `pose`, `c.width x c.height` RGB.
pub fn render(
    grid: &Grid,
    pose: &Isometry2<f64>,
    c: &CameraConfig,
    textures: &Textures,
) -> RgbImage {
    let f = focal_px(c);
    let cy = 0.5 * f64::from(c.height);
    let origin = pose.translation.vector;
    let heading = pose.rotation.angle();
    let mut img = RgbImage::new(c.width, c.height);
    for (x, col) in columns(grid, pose, c).iter().enumerate() {
        let a = heading + col.angle;
        let dir = Vector2::new(a.cos(), a.sin());
        let cos = col.angle.cos();
        for y in 0..c.height {
            // Height, at the wall's depth, of the ray through this row's centre.
            let rise = (cy - (f64::from(y) + 0.5)) / f;
            let z = c.height_m + rise * col.depth;
            let colour = if (0.0..=c.wall_height).contains(&z) {
                textures.colour(
                    Surface::Wall,
                    (col.hit.x, col.hit.y),
                    col.along,
                    z,
                    col.distance,
                )
            } else {
                // The floor (rise < 0) or the ceiling plane, where this row's ray meets it.
                let (surface, drop) = if rise < 0.0 {
                    (Surface::Floor, c.height_m)
                } else {
                    (Surface::Ceiling, c.wall_height - c.height_m)
                };
                let depth = drop / rise.abs();
                let p = origin + dir * (depth / cos);
                textures.colour(surface, (p.x, p.y), 0.0, 0.0, depth / cos)
            };
            img.put_pixel(x as u32, y, colour);
        }
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::CameraConfig;

    /// A closed 10 m x 10 m room, 0.05 m cells.
    fn room() -> Grid {
        let mut g = Grid::new(200, 200, 0.05, Vector2::zeros());
        g.fill_box(0.0, 0.0, 10.0, 0.1, true);
        g.fill_box(0.0, 9.9, 10.0, 10.0, true);
        g.fill_box(0.0, 0.0, 0.1, 10.0, true);
        g.fill_box(9.9, 0.0, 10.0, 10.0, true);
        g
    }

    /// The first free spot with room around it, scanning the plan from (x, y).
    fn free(g: &Grid, x: f64, y: f64) -> Vector2<f64> {
        (0..400)
            .map(|k| Vector2::new(x + 0.25 * f64::from(k % 20), y + 0.25 * f64::from(k / 20)))
            .find(|&p| !g.disc_hits(p, 0.5))
            .expect("a free spot")
    }

    fn kind(p: &image::Rgb<u8>) -> Surface {
        match p.0 {
            [255, 0, 0] => Surface::Wall,
            [0, 255, 0] => Surface::Floor,
            [0, 0, 255] => Surface::Ceiling,
            other => panic!("not a flat colour: {other:?}"),
        }
    }

    #[test]
    fn a_wall_at_a_known_distance_fills_the_expected_rows() {
        let c = CameraConfig::default();
        let g = room();
        // Facing +x from x = 7 m: the wall face at x = 9.9 m is 2.9 m ahead (the outer wall
        // cells start at 9.9 m).
        for (x0, d) in [(7.0, 2.9), (9.0, 0.9), (3.0, 6.9)] {
            let pose = Isometry2::new(Vector2::new(x0, 5.0), 0.0);
            let img = render(&g, &pose, &c, &Textures::Flat);
            let f = focal_px(&c);
            let cy = 0.5 * f64::from(c.height);
            let top = cy - f * (c.wall_height - c.height_m) / d;
            let bottom = cy + f * c.height_m / d;
            let mid = c.width / 2;
            for y in 0..c.height {
                let yc = f64::from(y) + 0.5;
                let expected = if yc < top - 0.5 {
                    Surface::Ceiling
                } else if yc > bottom + 0.5 {
                    Surface::Floor
                } else if yc > top + 0.5 && yc < bottom - 0.5 {
                    Surface::Wall
                } else {
                    continue; // a row the wall's edge crosses
                };
                assert_eq!(
                    kind(img.get_pixel(mid, y)),
                    expected,
                    "wall at {d} m, row {y} (wall rows {top:.1}..{bottom:.1})"
                );
            }
            let cols = columns(&g, &pose, &c);
            let centre = cols[mid as usize];
            assert!((centre.depth - d).abs() < 1e-6, "{centre:?}");
        }
    }

    #[test]
    fn turning_shifts_the_image_by_the_turned_columns() {
        let c = CameraConfig::default();
        let g = crate::world::generate::generate(3, &Default::default());
        let tex = Textures::for_world("gen3");
        let pose = Isometry2::new(free(&g, 4.0, 4.0), 0.4);
        let before = render(&g, &pose, &c, &tex);
        let before_cols = columns(&g, &pose, &c);
        // Turning left by (angle of column a) - (angle of column b) puts column a's ray into
        // column b. On a flat image plane a column's rows also scale with the cosine of its
        // angle, so the whole column moves unchanged between mirror columns (b = width - 1 -
        // a); a = 0 is a turn by the field of view less one column.
        for a in [0u32, 10, 40, 79] {
            let b = c.width - 1 - a;
            let turn = column_angle(&c, a) - column_angle(&c, b);
            let turned = Isometry2::new(pose.translation.vector, 0.4 + turn);
            let after = render(&g, &turned, &c, &tex);
            let after_cols = columns(&g, &turned, &c);
            let (da, db) = (before_cols[a as usize], after_cols[b as usize]);
            assert!((da.distance - db.distance).abs() < 1e-6, "{a} -> {b}");
            let differing = (0..c.height)
                .filter(|&y| before.get_pixel(a, y) != after.get_pixel(b, y))
                .count();
            // The same ray, so the same pixels but for rounding at a texel edge.
            assert!(differing <= 2, "{a} -> {b}: {differing} rows differ");
        }
        // And the view did change: most columns see something else after a real turn.
        let turned = Isometry2::new(pose.translation.vector, 0.4 + 0.6);
        assert_ne!(render(&g, &turned, &c, &tex), before);
    }

    #[test]
    fn views_are_deterministic_and_differ_between_worlds() {
        let c = CameraConfig::default();
        let g = crate::world::generate::generate(5, &Default::default());
        let pose = Isometry2::new(free(&g, 3.0, 3.0), 1.0);
        let a = render(&g, &pose, &c, &Textures::for_world("gen5"));
        let b = render(&g, &pose, &c, &Textures::for_world("gen5"));
        assert_eq!(a, b);
        assert_eq!(a.dimensions(), (160, 120));
        let other = render(&g, &pose, &c, &Textures::for_world("gen6"));
        let differing = a
            .pixels()
            .zip(other.pixels())
            .filter(|(p, q)| p != q)
            .count();
        assert!(differing > a.pixels().len() / 2, "{differing}");
    }
}
