//! Thompson sampling: draw one plausible mean per arm from its posterior and pull the largest.
//! [`ThompsonBeta`] is the Beta–Bernoulli model (rewards in [0, 1]); [`ThompsonGaussian`]
//! the Gaussian model with known noise (the 10-armed testbed's model exactly, and with its
//! defaults the Gaussian-prior Thompson sampling of Agrawal & Goyal 2013).

use super::{argmax_random_tie, Strategy};
use crate::rng::Rng;

/// Beta–Bernoulli Thompson sampling with a Beta(`alpha`, `beta`) prior per arm.
///
/// A reward r ∈ [0, 1] adds r to the arm's successes and 1 − r to its failures (exact for
/// Bernoulli rewards; the usual fractional extension otherwise). Rewards outside [0, 1] are
/// clamped into it.
#[derive(Clone, Debug)]
pub struct ThompsonBeta {
    alpha0: f64,
    beta0: f64,
    successes: Vec<f64>,
    failures: Vec<f64>,
    samples: Vec<f64>,
}

impl ThompsonBeta {
    /// Thompson sampling over `n_arms` arms with a Beta(`alpha`, `beta`) prior (both > 0).
    pub fn new(n_arms: usize, alpha: f64, beta: f64) -> Self {
        assert!(n_arms > 0, "a bandit needs at least one arm");
        assert!(
            alpha > 0.0 && beta > 0.0,
            "Beta prior parameters must be positive, got ({alpha}, {beta})"
        );
        Self {
            alpha0: alpha,
            beta0: beta,
            successes: vec![0.0; n_arms],
            failures: vec![0.0; n_arms],
            samples: vec![0.0; n_arms],
        }
    }

    /// The posterior Beta(a, b) of `arm`.
    pub fn posterior(&self, arm: usize) -> (f64, f64) {
        (
            self.alpha0 + self.successes[arm],
            self.beta0 + self.failures[arm],
        )
    }
}

impl Strategy for ThompsonBeta {
    fn n_arms(&self) -> usize {
        self.successes.len()
    }

    fn select(&mut self, rng: &mut Rng) -> usize {
        for arm in 0..self.samples.len() {
            let (a, b) = self.posterior(arm);
            self.samples[arm] = rng.beta(a, b);
        }
        argmax_random_tie(&self.samples, rng)
    }

    fn update(&mut self, arm: usize, reward: f64) {
        let r = reward.clamp(0.0, 1.0);
        self.successes[arm] += r;
        self.failures[arm] += 1.0 - r;
    }

    fn estimates(&self) -> Vec<f64> {
        (0..self.successes.len())
            .map(|arm| {
                let (a, b) = self.posterior(arm);
                a / (a + b)
            })
            .collect()
    }
}

/// Gaussian Thompson sampling with known noise standard deviation `noise_std` and a
/// conjugate prior N(`prior_mean`, noise_std² / `prior_strength`) per arm, i.e. the prior is
/// worth `prior_strength` observations. After n rewards with sum S the posterior is
/// N((prior_strength·prior_mean + S)/(prior_strength + n), noise_std²/(prior_strength + n)).
#[derive(Clone, Debug)]
pub struct ThompsonGaussian {
    prior_mean: f64,
    prior_strength: f64,
    noise_std: f64,
    counts: Vec<u64>,
    sums: Vec<f64>,
    samples: Vec<f64>,
}

impl ThompsonGaussian {
    /// Gaussian Thompson sampling over `n_arms` arms (`prior_strength` and `noise_std` > 0).
    pub fn new(n_arms: usize, prior_mean: f64, prior_strength: f64, noise_std: f64) -> Self {
        assert!(n_arms > 0, "a bandit needs at least one arm");
        assert!(
            prior_strength > 0.0 && noise_std > 0.0,
            "prior_strength and noise_std must be positive"
        );
        Self {
            prior_mean,
            prior_strength,
            noise_std,
            counts: vec![0; n_arms],
            sums: vec![0.0; n_arms],
            samples: vec![0.0; n_arms],
        }
    }

    /// The posterior (mean, standard deviation) of `arm`'s mean reward.
    pub fn posterior(&self, arm: usize) -> (f64, f64) {
        let k = self.prior_strength + self.counts[arm] as f64;
        (
            (self.prior_strength * self.prior_mean + self.sums[arm]) / k,
            self.noise_std / k.sqrt(),
        )
    }
}

impl Strategy for ThompsonGaussian {
    fn n_arms(&self) -> usize {
        self.counts.len()
    }

    fn select(&mut self, rng: &mut Rng) -> usize {
        for arm in 0..self.samples.len() {
            let (m, s) = self.posterior(arm);
            self.samples[arm] = rng.normal_with(m, s);
        }
        argmax_random_tie(&self.samples, rng)
    }

    fn update(&mut self, arm: usize, reward: f64) {
        self.counts[arm] += 1;
        self.sums[arm] += reward;
    }

    fn estimates(&self) -> Vec<f64> {
        (0..self.counts.len())
            .map(|arm| self.posterior(arm).0)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beta_posterior_counts() {
        let mut t = ThompsonBeta::new(2, 1.0, 1.0);
        for r in [1.0, 0.0, 1.0, 2.0, -3.0] {
            t.update(1, r);
        }
        // 2.0 clamps to a success, -3.0 to a failure.
        assert_eq!(t.posterior(1), (4.0, 3.0));
        assert_eq!(t.posterior(0), (1.0, 1.0));
        assert!((t.estimates()[1] - 4.0 / 7.0).abs() < 1e-12);
    }

    #[test]
    fn gaussian_posterior_matches_conjugate_formula() {
        let mut t = ThompsonGaussian::new(1, 0.5, 2.0, 3.0);
        t.update(0, 1.0);
        t.update(0, 4.0);
        let (m, s) = t.posterior(0);
        assert!((m - (2.0 * 0.5 + 5.0) / 4.0).abs() < 1e-12);
        assert!((s - 3.0 / 2.0).abs() < 1e-12);
    }

    #[test]
    fn concentrated_posteriors_pick_the_best_arm() {
        let mut rng = Rng::seed(3);
        let mut b = ThompsonBeta::new(3, 1.0, 1.0);
        let mut g = ThompsonGaussian::new(3, 0.0, 1.0, 1.0);
        for _ in 0..2000 {
            for (arm, p) in [(0, 0.2), (1, 0.8), (2, 0.5)] {
                let r = if rng.uniform() < p { 1.0 } else { 0.0 };
                b.update(arm, r);
                g.update(arm, r);
            }
        }
        let nb = (0..1000).filter(|_| b.select(&mut rng) == 1).count();
        let ng = (0..1000).filter(|_| g.select(&mut rng) == 1).count();
        assert!(nb >= 999 && ng >= 999, "{nb} {ng}");
    }
}
