//! Pictures of maps: a colour scale, the upsampled map blended over the picture, a legend strip
//! (colour bar, tick values, a title line in a built-in 3x5 bitmap font) and a contact sheet.
//! Only the `image` crate; no font crate (the font covers digits, capitals and a little
//! punctuation, which is all the legend writes).

use image::{Rgb, RgbImage};

/// A rectangle in picture pixels: where the patch grid lies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rect {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

impl Rect {
    /// `width` x `height` from the top-left corner.
    pub fn from_origin(width: u32, height: u32) -> Rect {
        Rect {
            x: 0,
            y: 0,
            width,
            height,
        }
    }
}

/// How a cell's value reaches the pixels it covers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Upsample {
    /// Every pixel of a cell shows the cell's value: one patch, one colour.
    #[default]
    Nearest,
    /// Bilinear between cell centres (missing cells of a partial last row are left out).
    Bilinear,
}

/// Viridis, sampled at nine stops (perceptually uniform, readable in grey and by most colour
/// blind readers).
const VIRIDIS: [[u8; 3]; 9] = [
    [68, 1, 84],
    [71, 44, 122],
    [59, 81, 139],
    [44, 113, 142],
    [33, 144, 141],
    [39, 173, 129],
    [92, 200, 99],
    [170, 220, 50],
    [253, 231, 37],
];

/// The colour of `t` in [0, 1] (clamped; NaN reads as 0).
pub fn colormap(t: f32) -> [u8; 3] {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let x = t * (VIRIDIS.len() - 1) as f32;
    let i = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let f = x - i as f32;
    let (a, b) = (VIRIDIS[i], VIRIDIS[i + 1]);
    core::array::from_fn(|c| (a[c] as f32 + f * (b[c] as f32 - a[c] as f32)).round() as u8)
}

/// Blends `cells` (row-major `rows x cols`; `None` = no patch there) over `picture` inside
/// `rect`, values mapped through `[0, hi]` to the colour scale, with opacity `alpha`.
pub fn blend_map(
    picture: &mut RgbImage,
    rect: Rect,
    (rows, cols): (usize, usize),
    cells: &[Option<f32>],
    hi: f32,
    alpha: f32,
    upsample: Upsample,
) {
    if rows == 0 || cols == 0 || rect.width == 0 || rect.height == 0 {
        return;
    }
    let inv = if hi > 0.0 { 1.0 / hi } else { 0.0 };
    let alpha = alpha.clamp(0.0, 1.0);
    let cell = |r: usize, c: usize| cells.get(r * cols + c).copied().flatten();
    for py in 0..rect.height {
        for px in 0..rect.width {
            // Position in cell units, cell (r, c) spans [c, c + 1) x [r, r + 1).
            let u = (px as f32 + 0.5) * cols as f32 / rect.width as f32;
            let v = (py as f32 + 0.5) * rows as f32 / rect.height as f32;
            let value = match upsample {
                Upsample::Nearest => cell((v as usize).min(rows - 1), (u as usize).min(cols - 1)),
                Upsample::Bilinear => bilinear(&cell, rows, cols, u - 0.5, v - 0.5),
            };
            let Some(value) = value else { continue };
            let (x, y) = (rect.x + px, rect.y + py);
            if x >= picture.width() || y >= picture.height() {
                continue;
            }
            let colour = colormap(value * inv);
            let p = picture.get_pixel_mut(x, y);
            for (v, c) in p.0.iter_mut().zip(colour) {
                *v = ((1.0 - alpha) * *v as f32 + alpha * c as f32).round() as u8;
            }
        }
    }
}

fn bilinear(
    cell: &impl Fn(usize, usize) -> Option<f32>,
    rows: usize,
    cols: usize,
    u: f32,
    v: f32,
) -> Option<f32> {
    let (u, v) = (
        u.clamp(0.0, (cols - 1) as f32),
        v.clamp(0.0, (rows - 1) as f32),
    );
    let (c0, r0) = (u.floor() as usize, v.floor() as usize);
    let (c1, r1) = ((c0 + 1).min(cols - 1), (r0 + 1).min(rows - 1));
    let (fu, fv) = (u - c0 as f32, v - r0 as f32);
    let mut acc = 0.0;
    let mut weight = 0.0;
    for (r, c, w) in [
        (r0, c0, (1.0 - fu) * (1.0 - fv)),
        (r0, c1, fu * (1.0 - fv)),
        (r1, c0, (1.0 - fu) * fv),
        (r1, c1, fu * fv),
    ] {
        if let Some(x) = cell(r, c) {
            acc += w * x;
            weight += w;
        }
    }
    // The nearest cell must exist, so a missing cell never borrows its neighbours' colour.
    cell(v.round() as usize, u.round() as usize)?;
    (weight > 0.0).then(|| acc / weight)
}

/// The picture in grey (Rec. 601 luma), so the colour scale alone carries hue.
pub fn greyscale(img: &RgbImage) -> RgbImage {
    let mut out = img.clone();
    for p in out.pixels_mut() {
        let [r, g, b] = p.0;
        let y = (0.299 * r as f32 + 0.587 * g as f32 + 0.114 * b as f32).round() as u8;
        p.0 = [y, y, y];
    }
    out
}

/// Height of the legend strip under each map picture.
pub const LEGEND_HEIGHT: u32 = 46;
/// Pixel size of one font dot in the legend (halved when a title would not fit).
const DOT: u32 = 2;
const BAR_HEIGHT: u32 = 10;
const BACKGROUND: Rgb<u8> = Rgb([24, 24, 24]);
const INK: Rgb<u8> = Rgb([235, 235, 235]);

/// A legend strip `width` wide: a title line, the colour bar from 0 to `hi`, and tick marks
/// with their values at 0, hi/2 and hi.
pub fn legend(width: u32, title: &str, hi: f32) -> RgbImage {
    let mut img = RgbImage::from_pixel(width.max(1), LEGEND_HEIGHT, BACKGROUND);
    let dot = if text_width(title, DOT) + 8 > width {
        1
    } else {
        DOT
    };
    draw_text(&mut img, 4, 3, title, INK, dot);
    let (x0, bar_w) = (4u32, width.saturating_sub(8).max(1));
    let y0 = 16;
    for x in 0..bar_w {
        let c = colormap((x as f32 + 0.5) / bar_w as f32);
        for y in y0..y0 + BAR_HEIGHT {
            put(&mut img, x0 + x, y, Rgb(c));
        }
    }
    for (i, t) in [0.0f32, 0.5, 1.0].iter().enumerate() {
        let x = x0 + ((bar_w - 1) as f32 * t).round() as u32;
        for y in y0 + BAR_HEIGHT..y0 + BAR_HEIGHT + 4 {
            put(&mut img, x, y, INK);
        }
        let label = format_value(hi * t);
        let w = text_width(&label, DOT);
        let lx = match i {
            0 => x,
            1 => x.saturating_sub(w / 2),
            _ => x.saturating_sub(w.saturating_sub(1)),
        };
        draw_text(&mut img, lx, y0 + BAR_HEIGHT + 6, &label, INK, DOT);
    }
    img
}

/// A short number for a tick: 3 significant digits, scientific below 0.001.
pub fn format_value(v: f32) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.abs() < 1e-3 || v.abs() >= 1e5 {
        format!("{v:.2e}").to_uppercase()
    } else if v.abs() < 1.0 {
        format!("{v:.3}")
    } else if v.abs() < 100.0 {
        format!("{v:.2}")
    } else {
        format!("{v:.0}")
    }
}

/// Stacks `top` above `bottom` (widths may differ; the narrower is padded).
pub fn stack(top: &RgbImage, bottom: &RgbImage) -> RgbImage {
    let w = top.width().max(bottom.width());
    let mut out = RgbImage::from_pixel(w, top.height() + bottom.height(), BACKGROUND);
    image::imageops::replace(&mut out, top, 0, 0);
    image::imageops::replace(&mut out, bottom, 0, top.height() as i64);
    out
}

/// The tiles side by side, `gap` pixels apart, on the legend background.
pub fn contact_sheet(tiles: &[RgbImage], gap: u32) -> RgbImage {
    let h = tiles.iter().map(|t| t.height()).max().unwrap_or(1);
    let w = tiles.iter().map(|t| t.width()).sum::<u32>() + gap * (tiles.len() as u32 + 1);
    let mut out = RgbImage::from_pixel(w.max(1), h + 2 * gap, BACKGROUND);
    let mut x = gap;
    for t in tiles {
        image::imageops::replace(&mut out, t, x as i64, gap as i64);
        x += t.width() + gap;
    }
    out
}

fn put(img: &mut RgbImage, x: u32, y: u32, c: Rgb<u8>) {
    if x < img.width() && y < img.height() {
        img.put_pixel(x, y, c);
    }
}

/// Pixel width of `text` in the legend font with `dot`-pixel dots.
pub fn text_width(text: &str, dot: u32) -> u32 {
    (text.chars().count() as u32 * 4 * dot).saturating_sub(dot)
}

/// Writes `text` (upper-cased; unknown characters as blanks) with its top-left at (x, y).
pub fn draw_text(img: &mut RgbImage, x: u32, y: u32, text: &str, c: Rgb<u8>, dot: u32) {
    for (i, ch) in text.chars().enumerate() {
        let rows = glyph(ch.to_ascii_uppercase());
        let gx = x + i as u32 * 4 * dot;
        for (r, bits) in rows.iter().enumerate() {
            for col in 0..3u32 {
                if bits & (0b100 >> col) != 0 {
                    for dy in 0..dot {
                        for dx in 0..dot {
                            put(img, gx + col * dot + dx, y + r as u32 * dot + dy, c);
                        }
                    }
                }
            }
        }
    }
}

/// 3x5 glyphs, one row per entry, bit 2 = left column.
fn glyph(c: char) -> [u8; 5] {
    match c {
        '0' => [7, 5, 5, 5, 7],
        '1' => [2, 6, 2, 2, 7],
        '2' => [7, 1, 7, 4, 7],
        '3' => [7, 1, 3, 1, 7],
        '4' => [5, 5, 7, 1, 1],
        '5' => [7, 4, 7, 1, 7],
        '6' => [7, 4, 7, 5, 7],
        '7' => [7, 1, 1, 2, 2],
        '8' => [7, 5, 7, 5, 7],
        '9' => [7, 5, 7, 1, 7],
        'A' => [2, 5, 7, 5, 5],
        'B' => [6, 5, 6, 5, 6],
        'C' => [3, 4, 4, 4, 3],
        'D' => [6, 5, 5, 5, 6],
        'E' => [7, 4, 6, 4, 7],
        'F' => [7, 4, 6, 4, 4],
        'G' => [3, 4, 5, 5, 3],
        'H' => [5, 5, 7, 5, 5],
        'I' => [7, 2, 2, 2, 7],
        'J' => [1, 1, 1, 5, 2],
        'K' => [5, 5, 6, 5, 5],
        'L' => [4, 4, 4, 4, 7],
        'M' => [5, 7, 7, 5, 5],
        'N' => [6, 5, 5, 5, 5],
        'O' => [2, 5, 5, 5, 2],
        'P' => [6, 5, 6, 4, 4],
        'Q' => [2, 5, 5, 6, 3],
        'R' => [6, 5, 6, 5, 5],
        'S' => [3, 4, 2, 1, 6],
        'T' => [7, 2, 2, 2, 2],
        'U' => [5, 5, 5, 5, 7],
        'V' => [5, 5, 5, 5, 2],
        'W' => [5, 5, 7, 7, 5],
        'X' => [5, 5, 2, 5, 5],
        'Y' => [5, 5, 2, 2, 2],
        'Z' => [7, 1, 2, 4, 7],
        '.' => [0, 0, 0, 0, 2],
        ',' => [0, 0, 0, 2, 4],
        ':' => [0, 2, 0, 2, 0],
        '-' => [0, 0, 7, 0, 0],
        '+' => [0, 2, 7, 2, 0],
        '=' => [0, 7, 0, 7, 0],
        '/' => [1, 1, 2, 4, 4],
        '(' => [1, 2, 2, 2, 1],
        ')' => [4, 2, 2, 2, 4],
        '%' => [5, 1, 2, 4, 5],
        '_' => [0, 0, 0, 0, 7],
        _ => [0; 5],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn colormap_ends_and_clamps() {
        assert_eq!(colormap(0.0), VIRIDIS[0]);
        assert_eq!(colormap(1.0), VIRIDIS[8]);
        assert_eq!(colormap(-3.0), VIRIDIS[0]);
        assert_eq!(colormap(7.0), VIRIDIS[8]);
        assert_eq!(colormap(f32::NAN), VIRIDIS[0]);
    }

    #[test]
    fn nearest_blend_paints_only_the_hot_cell_yellow() {
        let mut img = RgbImage::from_pixel(40, 20, Rgb([0, 0, 0]));
        let rect = Rect::from_origin(40, 20);
        let mut cells = vec![Some(0.0); 8];
        cells[5] = Some(2.0); // row 1, col 1 of 2 x 4: pixels x 10..20, y 10..20
        blend_map(&mut img, rect, (2, 4), &cells, 2.0, 1.0, Upsample::Nearest);
        assert_eq!(img.get_pixel(15, 15).0, VIRIDIS[8]);
        assert_eq!(img.get_pixel(5, 15).0, VIRIDIS[0]);
        assert_eq!(img.get_pixel(15, 5).0, VIRIDIS[0]);
    }

    #[test]
    fn missing_cells_stay_unpainted() {
        let mut img = RgbImage::from_pixel(20, 20, Rgb([9, 9, 9]));
        let rect = Rect::from_origin(20, 20);
        let cells = [Some(1.0), Some(1.0), Some(1.0), None];
        for up in [Upsample::Nearest, Upsample::Bilinear] {
            blend_map(&mut img, rect, (2, 2), &cells, 1.0, 1.0, up);
            assert_eq!(img.get_pixel(15, 15).0, [9, 9, 9], "{up:?}");
            assert_eq!(img.get_pixel(4, 4).0, VIRIDIS[8], "{up:?}");
        }
    }

    #[test]
    fn legend_has_the_bar_and_ink() {
        let l = legend(120, "PAP MAP 1/4", 0.5);
        assert_eq!(l.dimensions(), (120, LEGEND_HEIGHT));
        assert_eq!(l.get_pixel(4, 20).0, colormap(0.5 / 112.0));
        assert!(l.pixels().any(|p| *p == INK));
        assert_eq!(format_value(0.0), "0");
        assert_eq!(format_value(0.25), "0.250");
        assert_eq!(format_value(12.345), "12.35");
    }
}
