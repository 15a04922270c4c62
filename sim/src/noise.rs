//! Gaussian draws on the workspace's seeded splitmix64 stream.

use seeded::Rng;

/// A standard normal draw (Box-Muller; one of the pair is discarded to keep the stream simple).
pub fn gaussian(rng: &mut Rng) -> f64 {
    let u1 = f64::from(rng.unit()).max(1e-12);
    let u2 = f64::from(rng.unit());
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A seed for stream `index` of run `seed`, so episodes can be drawn independently.
pub fn substream(seed: u64, index: u64) -> Rng {
    let mut r = Rng::new(seed ^ index.wrapping_mul(0xA076_1D64_78BD_642F));
    r.next_u64();
    Rng::new(r.next_u64())
}
