//! The project's own seeded random number generator.
//!
//! Every random draw in maxent comes from an [`Rng`] (candle's CPU RNG cannot be seeded), so a
//! single-process run with a seed is reproducible. Independent streams are made with
//! [`Rng::fork`], which derives a child seed from the parent's state and a stream number.
//!
//! The generator is xoshiro256++ (Blackman & Vigna), seeded through splitmix64: small, fast,
//! `Clone`, and its whole state is four words that a checkpoint can store (it is serde-serializable).

use serde::{Deserialize, Serialize};

/// A seeded pseudo-random generator with the draws RL code needs.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Rng {
    s: [u64; 4],
    /// A second standard normal from the last Box–Muller pair, if unused (as its f64 bits).
    spare_normal: Option<u64>,
}

/// The golden-ratio increment of splitmix64, also used to spread a counter over 64 bits.
const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

/// The seed of a run resumed at counter `at` (env steps or updates): a stream fixed by the
/// run's seed and where it resumed, so a resumed run is reproducible and does not replay the
/// draws it already made.
pub fn resume_seed(seed: u64, at: u64) -> u64 {
    seed ^ at.wrapping_mul(GOLDEN)
}

impl Rng {
    /// A generator whose whole sequence is fixed by `seed`.
    pub fn seed(seed: u64) -> Self {
        let mut z = seed;
        let mut s = [0u64; 4];
        for w in &mut s {
            z = z.wrapping_add(GOLDEN);
            *w = splitmix64(z);
        }
        Self {
            s,
            spare_normal: None,
        }
    }

    /// A generator seeded from the operating system's entropy, for runs without `--seed`.
    pub fn from_entropy() -> Self {
        use rand::RngExt;
        Self::seed(rand::rng().random::<u64>())
    }

    /// An independent child generator for stream `stream` (an actor id, an env index, ...).
    pub fn fork(&mut self, stream: u64) -> Self {
        Self::seed(self.fork_seed(stream))
    }

    /// The seed of [`Rng::fork`]'s child for `stream` (`Rng::seed(r.fork_seed(i))` is
    /// `r.fork(i)`): for handing a stream to something that takes seeds, such as an
    /// environment's reset.
    pub fn fork_seed(&mut self, stream: u64) -> u64 {
        let base = self.next_u64();
        splitmix64(base ^ splitmix64(stream.wrapping_add(GOLDEN)))
    }

    /// A raw 64-bit draw (xoshiro256++).
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// A uniform draw in [0, 1) with 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// A uniform draw in [lo, hi).
    pub fn uniform_in(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// A uniform integer in 0..n. `n` must be positive.
    pub fn below(&mut self, n: usize) -> usize {
        assert!(n > 0, "Rng::below(0)");
        // Lemire's multiply-and-reject: unbiased.
        let n = n as u64;
        loop {
            let m = (self.next_u64() as u128) * (n as u128);
            let low = m as u64;
            if low >= n.wrapping_neg() % n {
                return (m >> 64) as usize;
            }
        }
    }

    /// A standard normal draw (Box–Muller, both values of each pair used).
    pub fn normal(&mut self) -> f64 {
        if let Some(z) = self.spare_normal.take() {
            return f64::from_bits(z);
        }
        // u1 in (0, 1] so that ln(u1) is finite.
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        let r = (-2.0 * u1.ln()).sqrt();
        let theta = std::f64::consts::TAU * u2;
        self.spare_normal = Some((r * theta.sin()).to_bits());
        r * theta.cos()
    }

    /// A normal draw with mean `mean` and standard deviation `std`.
    pub fn normal_with(&mut self, mean: f64, std: f64) -> f64 {
        mean + std * self.normal()
    }

    /// `n` standard normal draws as f32.
    pub fn normal_vec_f32(&mut self, n: usize) -> Vec<f32> {
        (0..n).map(|_| self.normal() as f32).collect()
    }

    /// A Gamma(shape, 1) draw (Marsaglia–Tsang), for Beta draws in Thompson sampling.
    pub fn gamma(&mut self, shape: f64) -> f64 {
        assert!(shape > 0.0, "gamma shape must be positive");
        if shape < 1.0 {
            // Boost: Gamma(a) = Gamma(a + 1) * U^(1/a).
            let u = 1.0 - self.uniform();
            return self.gamma(shape + 1.0) * u.powf(1.0 / shape);
        }
        let d = shape - 1.0 / 3.0;
        let c = 1.0 / (9.0 * d).sqrt();
        loop {
            let x = self.normal();
            let v = 1.0 + c * x;
            if v <= 0.0 {
                continue;
            }
            let v = v * v * v;
            let u = 1.0 - self.uniform();
            if u.ln() < 0.5 * x * x + d - d * v + d * v.ln() {
                return d * v;
            }
        }
    }

    /// A Beta(a, b) draw.
    pub fn beta(&mut self, a: f64, b: f64) -> f64 {
        let x = self.gamma(a);
        let y = self.gamma(b);
        x / (x + y)
    }
}

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(GOLDEN);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_sequence() {
        let mut a = Rng::seed(7);
        let mut b = Rng::seed(7);
        for _ in 0..100 {
            assert_eq!(a.next_u64(), b.next_u64());
        }
    }

    #[test]
    fn normal_moments() {
        let mut r = Rng::seed(1);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "var {var}");
    }

    #[test]
    fn beta_mean() {
        let mut r = Rng::seed(2);
        let n = 100_000;
        let m = (0..n).map(|_| r.beta(2.0, 5.0)).sum::<f64>() / n as f64;
        assert!((m - 2.0 / 7.0).abs() < 0.005, "mean {m}");
    }

    #[test]
    fn below_is_uniform() {
        let mut r = Rng::seed(5);
        let mut counts = [0usize; 3];
        for _ in 0..30_000 {
            counts[r.below(3)] += 1;
        }
        assert!(
            counts.iter().all(|&c| (9_500..10_500).contains(&c)),
            "{counts:?}"
        );
    }

    #[test]
    fn clone_continues_the_same_sequence() {
        let mut a = Rng::seed(9);
        a.normal();
        let mut b = a.clone();
        assert_eq!(a.normal(), b.normal());
        assert_eq!(a.next_u64(), b.next_u64());
    }

    #[test]
    fn forks_differ() {
        let mut r = Rng::seed(3);
        let mut a = r.fork(0);
        let mut b = r.fork(1);
        assert_ne!(a.next_u64(), b.next_u64());
    }
}
