//! Upper-confidence-bound arm selection: pull argmaxᵢ x̄ᵢ + c·sqrt(ln t / nᵢ), where t is the
//! number of pulls so far and nᵢ those of arm i. c = √2 is UCB1 (Auer, Cesa-Bianchi & Fischer
//! 2002), whose regret bound [`super::bandit::ucb1_regret_bound`] computes; c = 2 is the
//! setting of Sutton & Barto's Fig. 2.4.

use super::{argmax_random_tie, ArmStats, Strategy};
use crate::rng::Rng;

/// UCB with exploration constant `c`. Each arm is pulled once first, in index order; after
/// that ties in the index are broken at random.
#[derive(Clone, Debug)]
pub struct Ucb {
    stats: ArmStats,
    c: f64,
    scores: Vec<f64>,
}

impl Ucb {
    /// UCB over `n_arms` arms with bonus constant `c` (≥ 0).
    pub fn new(n_arms: usize, c: f64) -> Self {
        assert!(c >= 0.0, "UCB constant c must be non-negative, got {c}");
        Self {
            stats: ArmStats::new(n_arms, 0.0),
            c,
            scores: vec![0.0; n_arms],
        }
    }

    /// UCB1: c = √2.
    pub fn ucb1(n_arms: usize) -> Self {
        Self::new(n_arms, std::f64::consts::SQRT_2)
    }

    /// Pulls per arm so far.
    pub fn counts(&self) -> &[u64] {
        &self.stats.counts
    }

    /// The current index x̄ᵢ + c·sqrt(ln t / nᵢ) per arm (+∞ for unpulled arms).
    pub fn indices(&self) -> Vec<f64> {
        let ln_t = (self.stats.total() as f64).ln();
        self.stats
            .counts
            .iter()
            .zip(&self.stats.means)
            .map(|(&n, &m)| {
                if n == 0 {
                    f64::INFINITY
                } else {
                    m + self.c * (ln_t / n as f64).sqrt()
                }
            })
            .collect()
    }
}

impl Strategy for Ucb {
    fn n_arms(&self) -> usize {
        self.stats.counts.len()
    }

    fn select(&mut self, rng: &mut Rng) -> usize {
        if let Some(first_unpulled) = self.stats.counts.iter().position(|&n| n == 0) {
            return first_unpulled;
        }
        let ln_t = (self.stats.total() as f64).ln();
        for ((s, &n), &m) in self
            .scores
            .iter_mut()
            .zip(&self.stats.counts)
            .zip(&self.stats.means)
        {
            *s = m + self.c * (ln_t / n as f64).sqrt();
        }
        argmax_random_tie(&self.scores, rng)
    }

    fn update(&mut self, arm: usize, reward: f64) {
        self.stats.record(arm, reward);
    }

    fn estimates(&self) -> Vec<f64> {
        self.stats.means.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn index_formula() {
        let mut u = Ucb::new(2, 2.0);
        u.update(0, 1.0);
        u.update(1, 0.0);
        u.update(1, 1.0);
        let idx = u.indices();
        let ln3 = 3f64.ln();
        assert!((idx[0] - (1.0 + 2.0 * ln3.sqrt())).abs() < 1e-12);
        assert!((idx[1] - (0.5 + 2.0 * (ln3 / 2.0).sqrt())).abs() < 1e-12);
        let mut rng = Rng::seed(0);
        assert_eq!(u.select(&mut rng), 0);
    }

    #[test]
    fn zero_c_is_greedy_after_init() {
        let mut u = Ucb::new(3, 0.0);
        let mut rng = Rng::seed(0);
        for (arm, r) in [(0, 0.2), (1, 0.9), (2, 0.5)] {
            assert_eq!(u.select(&mut rng), arm);
            u.update(arm, r);
        }
        assert!((0..10).all(|_| u.select(&mut rng) == 1));
    }
}
