//! SplitMix64 (Steele, Lea, Flood 2014): small, seedable, and good enough for weights, frames
//! and fault dice. Not for anything that needs unpredictability.

#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    pub const fn new(seed: u64) -> Self {
        Rng(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [-1, 1), on a grid of 2^-23 (24 random bits, so every value is exact in f32).
    pub fn uniform(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 23) as f32 - 1.0
    }

    /// Uniform in [0, 1), from the same 24 bits as [`uniform`](Self::uniform).
    pub fn unit(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Uniform in [-scale, scale). Equal, bit for bit, to `(unit() * 2 - 1) * scale`: both
    /// scalings by 2 are exact, which the bridge tests' recorded streams rely on.
    pub fn symmetric(&mut self, scale: f32) -> f32 {
        self.uniform() * scale
    }

    /// Uniform in 0..n (with the small modulo bias, irrelevant here). `n` must not be 0.
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n as u64) as usize
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f32) -> bool {
        self.unit() < p
    }
}

#[cfg(test)]
mod tests {
    use super::Rng;

    #[test]
    fn matches_the_published_splitmix64_sequence() {
        // The reference implementation's first outputs for seed 1234567 (Vigna's splitmix64.c).
        let mut r = Rng::new(1_234_567);
        let got: Vec<u64> = (0..5).map(|_| r.next_u64()).collect();
        assert_eq!(
            got,
            [
                6_457_827_717_110_365_317,
                3_203_168_211_198_807_973,
                9_817_491_932_198_370_423,
                4_593_380_528_125_082_431,
                16_408_922_859_458_223_821,
            ]
        );
    }

    #[test]
    fn symmetric_is_the_affine_map_of_unit() {
        let (mut a, mut b) = (Rng::new(9), Rng::new(9));
        for _ in 0..10_000 {
            let s = 0.37;
            assert_eq!(
                a.symmetric(s).to_bits(),
                ((b.unit() * 2.0 - 1.0) * s).to_bits()
            );
        }
    }

    #[test]
    fn ranges_hold() {
        let mut r = Rng::new(3);
        for _ in 0..10_000 {
            let u = r.uniform();
            assert!((-1.0..1.0).contains(&u), "{u}");
            let v = r.unit();
            assert!((0.0..1.0).contains(&v), "{v}");
            assert!(r.below(7) < 7);
        }
    }
}
