//! Sliding-window UCB with ε-uniform pulls: the meta-controller Agent57 (Badia et al. 2020)
//! uses to choose, per episode, which exploration arm (a (β, γ) pair) an actor runs, from the
//! episode returns. Only the last τ pulls count, so it tracks a non-stationary bandit.
//!
//! At pull k (0-based): for k < N it pulls arm k; otherwise with probability ε a uniformly
//! random arm, and else argmaxₐ μ̂(a, τ) + β·sqrt(1 / N(a, τ)), where N(a, τ) and μ̂(a, τ) are
//! the count and mean reward of arm a among the last τ pulls. An arm absent from the window
//! has an infinite index (ties among such arms broken at random).

use std::collections::VecDeque;

use super::{argmax_random_tie, Strategy};
use crate::rng::Rng;

/// Agent57's window τ.
pub const AGENT57_WINDOW: usize = 160;
/// Agent57's bonus weight β.
pub const AGENT57_BETA: f64 = 1.0;
/// Agent57's ε of uniform pulls.
pub const AGENT57_EPSILON: f64 = 0.5;

/// Sliding-window UCB over `n_arms` arms; see the module documentation.
#[derive(Clone, Debug)]
pub struct SlidingWindowUcb {
    window: usize,
    beta: f64,
    epsilon: f64,
    /// The last `window` pulls, oldest first.
    history: VecDeque<(usize, f64)>,
    counts: Vec<usize>,
    sums: Vec<f64>,
    steps: u64,
    /// Evictions since `sums` was last recomputed from `history` (bounds rounding drift).
    evictions: usize,
    scores: Vec<f64>,
}

impl SlidingWindowUcb {
    /// A sliding-window UCB with window τ = `window` (≥ 1), bonus weight `beta` (≥ 0) and
    /// uniform-pull probability `epsilon` ∈ [0, 1].
    pub fn new(n_arms: usize, window: usize, beta: f64, epsilon: f64) -> Self {
        assert!(n_arms > 0, "a bandit needs at least one arm");
        assert!(window > 0, "the window must hold at least one pull");
        assert!(beta >= 0.0, "beta must be non-negative");
        assert!((0.0..=1.0).contains(&epsilon), "epsilon must be in [0, 1]");
        Self {
            window,
            beta,
            epsilon,
            history: VecDeque::with_capacity(window + 1),
            counts: vec![0; n_arms],
            sums: vec![0.0; n_arms],
            steps: 0,
            evictions: 0,
            scores: vec![0.0; n_arms],
        }
    }

    /// Agent57's settings: τ = 160, β = 1, ε = 0.5.
    pub fn agent57(n_arms: usize) -> Self {
        Self::new(n_arms, AGENT57_WINDOW, AGENT57_BETA, AGENT57_EPSILON)
    }

    /// N(a, τ): pulls of each arm among the last τ pulls.
    pub fn window_counts(&self) -> &[usize] {
        &self.counts
    }

    /// μ̂(a, τ): mean reward of each arm among the last τ pulls (NaN for an arm absent from
    /// the window).
    pub fn window_means(&self) -> Vec<f64> {
        self.counts
            .iter()
            .zip(&self.sums)
            .map(|(&n, &s)| if n == 0 { f64::NAN } else { s / n as f64 })
            .collect()
    }

    /// Pulls recorded in total (not only in the window).
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The pulls currently in the window, oldest first.
    pub fn window_pulls(&self) -> impl Iterator<Item = (usize, f64)> + '_ {
        self.history.iter().copied()
    }
}

impl Strategy for SlidingWindowUcb {
    fn n_arms(&self) -> usize {
        self.counts.len()
    }

    fn select(&mut self, rng: &mut Rng) -> usize {
        let n_arms = self.counts.len();
        if self.steps < n_arms as u64 {
            return self.steps as usize;
        }
        if self.epsilon > 0.0 && rng.uniform() < self.epsilon {
            return rng.below(n_arms);
        }
        for ((s, &n), &sum) in self.scores.iter_mut().zip(&self.counts).zip(&self.sums) {
            *s = if n == 0 {
                f64::INFINITY
            } else {
                let n = n as f64;
                sum / n + self.beta * (1.0 / n).sqrt()
            };
        }
        argmax_random_tie(&self.scores, rng)
    }

    fn update(&mut self, arm: usize, reward: f64) {
        assert!(arm < self.counts.len(), "arm {arm} out of range");
        self.steps += 1;
        self.history.push_back((arm, reward));
        self.counts[arm] += 1;
        self.sums[arm] += reward;
        if self.history.len() > self.window {
            let (old_arm, old_reward) = self.history.pop_front().expect("window is non-empty");
            self.counts[old_arm] -= 1;
            self.sums[old_arm] -= old_reward;
            self.evictions += 1;
            if self.evictions >= self.window {
                self.evictions = 0;
                self.sums.iter_mut().for_each(|s| *s = 0.0);
                for &(a, r) in &self.history {
                    self.sums[a] += r;
                }
            }
        }
    }

    fn estimates(&self) -> Vec<f64> {
        self.window_means()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_statistics_after_wrap() {
        let mut s = SlidingWindowUcb::new(3, 4, 1.0, 0.0);
        for (arm, r) in [(0, 1.0), (1, 2.0), (2, 3.0), (0, 5.0), (1, 7.0), (1, 9.0)] {
            s.update(arm, r);
        }
        // Window holds the last 4: (2,3), (0,5), (1,7), (1,9).
        assert_eq!(s.window_counts(), &[1, 2, 1]);
        let m = s.window_means();
        assert_eq!(m, vec![5.0, 8.0, 3.0]);
        assert_eq!(s.steps(), 6);
        assert_eq!(s.window_pulls().count(), 4);
    }

    #[test]
    fn absent_arm_has_infinite_index() {
        let mut rng = Rng::seed(0);
        let mut s = SlidingWindowUcb::new(3, 3, 0.0, 0.0);
        for a in 0..3 {
            assert_eq!(s.select(&mut rng), a);
            s.update(a, 1.0);
        }
        // Arm 1 and 2 leave the window; arm 0 fills it with good rewards.
        for _ in 0..3 {
            s.update(0, 10.0);
        }
        assert_eq!(s.window_counts(), &[3, 0, 0]);
        let picks: Vec<usize> = (0..50).map(|_| s.select(&mut rng)).collect();
        assert!(picks.iter().all(|&a| a == 1 || a == 2));
        assert!(picks.contains(&1) && picks.contains(&2));
    }

    #[test]
    fn ucb_index_prefers_fewer_pulls_at_equal_means() {
        let mut rng = Rng::seed(0);
        let mut s = SlidingWindowUcb::new(2, 10, 1.0, 0.0);
        for _ in 0..4 {
            s.update(0, 0.5);
        }
        s.update(1, 0.5);
        assert_eq!(s.select(&mut rng), 1);
    }
}
