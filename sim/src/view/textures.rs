//! Procedural textures for the egocentric view, seeded per world and per region so that
//! views of different rooms differ, as the features a ViT sees must. The grid carries no room
//! labels, so a region is a square block of the floor plan (`REGION` metres): in the
//! generated plans that is about a room's size.

use image::Rgb;
use seeded::Rng;

/// Side of a texture region (m).
pub const REGION: f64 = 3.0;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Surface {
    Wall,
    Floor,
    Ceiling,
}

/// How surfaces are painted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Textures {
    /// Seeded colours and patterns per region.
    Seeded(u64),
    /// One flat colour per surface (walls red, floor green, ceiling blue): for geometry tests.
    Flat,
}

fn region(x: f64, y: f64) -> (i64, i64) {
    ((x / REGION).floor() as i64, (y / REGION).floor() as i64)
}

fn region_rng(seed: u64, surface: Surface, (rx, ry): (i64, i64)) -> Rng {
    let s = seed
        ^ (rx as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (ry as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (surface as u64).wrapping_mul(0x1656_67B1_9E37_79F9);
    let mut r = Rng::new(s);
    r.next_u64();
    r
}

fn base_colour(rng: &mut Rng, lo: f32, hi: f32) -> [f32; 3] {
    [0; 3].map(|_| lo + (hi - lo) * rng.unit())
}

/// A stripe of width `w` every `period` along `t`.
fn stripe(t: f64, period: f64, w: f64) -> bool {
    t.rem_euclid(period) < w
}

impl Textures {
    /// Seeded from the world's name, so a map looks the same in every run.
    pub fn for_world(name: &str) -> Self {
        let seed = name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
        });
        Textures::Seeded(seed)
    }

    /// The colour of `surface` at world point (x, y) (for walls, x, y is the hit point and
    /// `u` runs along the wall face, `z` up it), dimmed by `distance`.
    pub fn colour(
        &self,
        surface: Surface,
        (x, y): (f64, f64),
        u: f64,
        z: f64,
        distance: f64,
    ) -> Rgb<u8> {
        let seed = match *self {
            Textures::Flat => {
                return Rgb(match surface {
                    Surface::Wall => [255, 0, 0],
                    Surface::Floor => [0, 255, 0],
                    Surface::Ceiling => [0, 0, 255],
                })
            }
            Textures::Seeded(seed) => seed,
        };
        let mut rng = region_rng(seed, surface, region(x, y));
        let (c, shade) = match surface {
            Surface::Wall => {
                let c = base_colour(&mut rng, 0.35, 0.95);
                // Panels of a seeded width with dark seams, a skirting board, and a band
                // at a seeded height.
                let panel = 0.5 + 1.5 * f64::from(rng.unit());
                let band = 0.8 + 0.6 * f64::from(rng.unit());
                let shade = if z < 0.1 {
                    0.45
                } else if stripe(u, panel, 0.04) {
                    0.6
                } else if (z - band).abs() < 0.05 {
                    0.75
                } else {
                    1.0
                };
                (c, shade)
            }
            Surface::Floor => {
                let a = base_colour(&mut rng, 0.2, 0.8);
                let tile = 0.3 + 0.5 * f64::from(rng.unit());
                let odd = ((x / tile).floor() as i64 + (y / tile).floor() as i64) & 1 == 1;
                (a, if odd { 0.7 } else { 1.0 })
            }
            Surface::Ceiling => {
                let a = base_colour(&mut rng, 0.75, 0.95);
                let lamp = stripe(x, 2.0, 0.3) && stripe(y, 2.0, 0.3);
                (a, if lamp { 1.1 } else { 0.9 })
            }
        };
        // Light falls off with distance, a depth cue a ViT can pick up as in real images.
        let light = shade / (1.0 + 0.08 * distance.max(0.0));
        Rgb(c.map(|v| (f64::from(v) * light * 255.0).clamp(0.0, 255.0) as u8))
    }
}
