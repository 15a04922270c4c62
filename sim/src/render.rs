//! Top-down pictures of episodes, as the paper's trajectory figures: the map (obstacles dark,
//! the planner's margin light grey), the shortest path (green), the driven path coloured by
//! speed (blue standing, red at 0.7 m/s), where the supervisor intervened (magenta dots), the
//! start (disc) and the goal (square); the frame is green for a success, red otherwise. A
//! contact sheet tiles the episodes' pictures.

use image::{imageops, Rgb, RgbImage};
use nalgebra::Vector2;

use crate::run::EpisodeRun;

/// Pixels per cell.
const SCALE: u32 = 2;

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

fn disc(img: &mut RgbImage, (cx, cy): (i64, i64), r: i64, c: Rgb<u8>) {
    for dy in -r..=r {
        for dx in -r..=r {
            if dx * dx + dy * dy <= r * r {
                put(img, cx + dx, cy + dy, c);
            }
        }
    }
}

fn line(img: &mut RgbImage, a: (i64, i64), b: (i64, i64), c: Rgb<u8>, width: i64) {
    let n = (b.0 - a.0).abs().max((b.1 - a.1).abs()).max(1);
    for i in 0..=n {
        let x = a.0 + (b.0 - a.0) * i / n;
        let y = a.1 + (b.1 - a.1) * i / n;
        disc(img, (x, y), width / 2, c);
    }
}

/// Blue (0) to red (1) through green and yellow.
fn speed_colour(t: f32) -> Rgb<u8> {
    let t = t.clamp(0.0, 1.0);
    let stops: [(f32, [u8; 3]); 4] = [
        (0.0, [40, 60, 220]),
        (0.35, [30, 170, 90]),
        (0.7, [240, 200, 30]),
        (1.0, [220, 40, 30]),
    ];
    for w in stops.windows(2) {
        let ((t0, c0), (t1, c1)) = (w[0], w[1]);
        if t <= t1 {
            let k = (t - t0) / (t1 - t0);
            let mix =
                |i: usize| (f32::from(c0[i]) + k * (f32::from(c1[i]) - f32::from(c0[i]))) as u8;
            return Rgb([mix(0), mix(1), mix(2)]);
        }
    }
    Rgb([220, 40, 30])
}

/// The picture of one episode.
pub fn episode_picture(ep: &EpisodeRun<'_>, v_max: f32) -> RgbImage {
    let grid = &ep.world.grid;
    let (w, h) = (grid.width() as u32, grid.height() as u32);
    let mut img = RgbImage::new(w * SCALE, h * SCALE);
    let res = grid.resolution();
    let origin = grid.origin();
    let px = |p: Vector2<f64>| -> (i64, i64) {
        let q = (p - origin) / res * f64::from(SCALE);
        (q.x as i64, (f64::from(h * SCALE) - q.y) as i64)
    };
    for y in 0..h {
        for x in 0..w {
            let c = (x as isize, y as isize);
            let colour = if grid.is_occupied(c) {
                Rgb([60, 60, 60])
            } else if ep.world.inflated.is_occupied(c) {
                Rgb([225, 225, 225])
            } else {
                Rgb([255, 255, 255])
            };
            for dy in 0..SCALE {
                for dx in 0..SCALE {
                    img.put_pixel(x * SCALE + dx, (h - 1 - y) * SCALE + dy, colour);
                }
            }
        }
    }
    for seg in ep.spec.shortest_path.windows(2) {
        line(&mut img, px(seg[0]), px(seg[1]), Rgb([120, 200, 120]), 1);
    }
    let mut last = px(ep.spec.start.translation.vector);
    for t in ep.trace {
        let p = px(Vector2::new(f64::from(t.x), f64::from(t.y)));
        line(
            &mut img,
            last,
            p,
            speed_colour(t.speed / v_max.max(1e-3)),
            3,
        );
        last = p;
    }
    for t in ep.trace.iter().filter(|t| t.intervened).step_by(3) {
        disc(
            &mut img,
            px(Vector2::new(f64::from(t.x), f64::from(t.y))),
            1,
            Rgb([230, 0, 200]),
        );
    }
    disc(
        &mut img,
        px(ep.spec.start.translation.vector),
        5,
        Rgb([200, 0, 160]),
    );
    let g = px(ep.spec.goal);
    for dy in -5..=5 {
        for dx in -5..=5 {
            put(&mut img, g.0 + dx, g.1 + dy, Rgb([200, 0, 160]));
        }
    }
    let frame = if ep.result.success {
        Rgb([40, 170, 60])
    } else {
        Rgb([210, 40, 40])
    };
    let (iw, ih) = img.dimensions();
    for i in 0..iw {
        for k in 0..3 {
            img.put_pixel(i, k, frame);
            img.put_pixel(i, ih - 1 - k, frame);
        }
    }
    for j in 0..ih {
        for k in 0..3 {
            img.put_pixel(k, j, frame);
            img.put_pixel(iw - 1 - k, j, frame);
        }
    }
    img
}

/// Tiles `pictures` (each scaled to `tile` pixels wide) in rows of `columns`.
pub fn contact_sheet(pictures: &[RgbImage], tile: u32, columns: usize) -> RgbImage {
    let columns = columns.max(1);
    let thumbs: Vec<RgbImage> = pictures
        .iter()
        .map(|p| {
            let h = (f64::from(p.height()) * f64::from(tile) / f64::from(p.width().max(1))) as u32;
            imageops::resize(p, tile, h.max(1), imageops::FilterType::Triangle)
        })
        .collect();
    let row_h = thumbs.iter().map(|t| t.height()).max().unwrap_or(1);
    let rows = thumbs.len().div_ceil(columns).max(1);
    let gap = 4;
    let mut sheet = RgbImage::from_pixel(
        columns as u32 * (tile + gap) + gap,
        rows as u32 * (row_h + gap) + gap,
        Rgb([255, 255, 255]),
    );
    for (i, t) in thumbs.iter().enumerate() {
        let (c, r) = ((i % columns) as u32, (i / columns) as u32);
        imageops::overlay(
            &mut sheet,
            t,
            i64::from(gap + c * (tile + gap)),
            i64::from(gap + r * (row_h + gap)),
        );
    }
    sheet
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colour_map_ends() {
        assert_eq!(speed_colour(0.0), Rgb([40, 60, 220]));
        assert_eq!(speed_colour(1.0), Rgb([220, 40, 30]));
        assert_eq!(speed_colour(7.0), Rgb([220, 40, 30]));
    }

    #[test]
    fn sheet_tiles_in_rows() {
        let p = vec![RgbImage::new(100, 50); 5];
        let s = contact_sheet(&p, 40, 2);
        assert_eq!(s.width(), 2 * 44 + 4);
        assert_eq!(s.height(), 3 * (20 + 4) + 4);
    }
}
