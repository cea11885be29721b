//! Exploration strategies and bandits.
//!
//! Two uses share this module:
//!
//! * **Actors** pick actions with [`epsilon::epsilon_greedy`] under an
//!   [`epsilon::EpsilonSchedule`], with the Ape-X per-actor ε of [`apex`]. How an actor
//!   explores is an [`ExplorationSpec`] (the `--explore` flag: `policy`, `eps:…`, `apex:…`,
//!   `bandit:…`, `pink`, `colored:…`), which sets each env's [`Arm`] (ε, noise scale) or
//!   replaces the policy's white noise by [`colored`] noise; the actor crate runs it.
//! * **Arm selection** (a bandit over exploration settings, e.g. Agent57's meta-controller
//!   choosing an arm per episode from episode returns, or the textbook bandit experiments) goes
//!   through the [`Strategy`] trait: ε-greedy ([`epsilon::EpsilonGreedy`]), UCB
//!   ([`ucb::Ucb`]), Thompson sampling ([`thompson::ThompsonBeta`],
//!   [`thompson::ThompsonGaussian`]) and sliding-window UCB ([`sw_ucb::SlidingWindowUcb`]).
//!   A [`StrategySpec`] names a strategy and its parameters (serialisable, parseable from
//!   `name:key=value,...`) and builds it.
//!
//! Both specs are written in one text form, `NAME[:ITEM,ITEM,...]` (an item `key=value` or a
//! bare value), split in one place (`grammar.rs`); `bandit:ucb,c=2` hands its strategy's items
//! to [`StrategySpec`] as they are.
//!
//! [`bandit`] holds the experiment runners (the 10-armed Gaussian testbed and the Bernoulli
//! regret experiment with its theoretical bounds); they are pure and deterministic given a seed.

pub mod apex;
pub mod arm;
pub mod bandit;
pub mod colored;
pub mod epsilon;
pub mod exploration_spec;
mod grammar;
pub mod spec;
pub mod sw_ucb;
pub mod thompson;
pub mod ucb;

pub use apex::{apex_epsilon, apex_epsilons, APEX_ALPHA, APEX_EPSILON};
pub use arm::Arm;
pub use colored::ColoredNoise;
pub use epsilon::{epsilon_greedy, EpsilonGreedy, EpsilonSchedule};
pub use exploration_spec::{BanditReward, BanditSpec, ExplorationSpec, ExplorationSpecError};
pub use spec::{SpecError, StrategySpec};
pub use sw_ucb::SlidingWindowUcb;
pub use thompson::{ThompsonBeta, ThompsonGaussian};
pub use ucb::Ucb;

use crate::rng::Rng;

/// A bandit arm-selection rule: call [`Strategy::select`], pull that arm, then report the
/// reward with [`Strategy::update`], alternately.
///
/// `Send` so that experiment runners (and actor threads) can own strategies.
pub trait Strategy: Send {
    /// The number of arms this strategy chooses among.
    fn n_arms(&self) -> usize;

    /// The arm to pull next. Any randomness (exploration, tie-breaking, posterior samples)
    /// comes from `rng`.
    fn select(&mut self, rng: &mut Rng) -> usize;

    /// Records that `arm` was pulled and paid `reward`.
    fn update(&mut self, arm: usize, reward: f64);

    /// The strategy's current value estimate per arm (sample means, window means or
    /// posterior means), for logging.
    fn estimates(&self) -> Vec<f64>;
}

/// The index of the largest value, ties broken uniformly at random (reservoir sampling, so the
/// rng is only drawn from when there is a tie). NaNs are never chosen unless all are NaN, in
/// which case 0 is returned. `values` must be non-empty.
pub fn argmax_random_tie(values: &[f64], rng: &mut Rng) -> usize {
    assert!(!values.is_empty(), "argmax of an empty slice");
    let mut best = 0;
    let mut best_v = f64::NEG_INFINITY;
    let mut ties = 0usize;
    for (i, &v) in values.iter().enumerate() {
        if v > best_v {
            best = i;
            best_v = v;
            ties = 1;
        } else if v == best_v {
            ties += 1;
            if rng.below(ties) == 0 {
                best = i;
            }
        }
    }
    best
}

/// Running count and sample mean per arm, shared by the sample-average strategies.
#[derive(Clone, Debug)]
pub(crate) struct ArmStats {
    pub(crate) counts: Vec<u64>,
    pub(crate) means: Vec<f64>,
}

impl ArmStats {
    pub(crate) fn new(n_arms: usize, initial: f64) -> Self {
        assert!(n_arms > 0, "a bandit needs at least one arm");
        Self {
            counts: vec![0; n_arms],
            means: vec![initial; n_arms],
        }
    }

    /// Incremental sample average: the first reward replaces the initial value.
    pub(crate) fn record(&mut self, arm: usize, reward: f64) {
        self.counts[arm] += 1;
        let n = self.counts[arm] as f64;
        self.means[arm] += (reward - self.means[arm]) / n;
    }

    pub(crate) fn total(&self) -> u64 {
        self.counts.iter().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn argmax_breaks_ties_uniformly() {
        let mut rng = Rng::seed(11);
        let v = [1.0, 3.0, 0.0, 3.0, 3.0];
        let mut hits = [0usize; 5];
        for _ in 0..30_000 {
            hits[argmax_random_tie(&v, &mut rng)] += 1;
        }
        assert_eq!(hits[0] + hits[2], 0);
        for &h in &[hits[1], hits[3], hits[4]] {
            assert!((h as f64 - 10_000.0).abs() < 400.0, "{hits:?}");
        }
    }

    #[test]
    fn argmax_unique_and_infinite() {
        let mut rng = Rng::seed(1);
        assert_eq!(argmax_random_tie(&[0.5, 2.0, -1.0], &mut rng), 1);
        assert_eq!(argmax_random_tie(&[0.5, f64::INFINITY, 9.0], &mut rng), 1);
        assert_eq!(argmax_random_tie(&[f64::NAN, 1.0], &mut rng), 1);
    }

    #[test]
    fn arm_stats_sample_average_replaces_initial() {
        let mut s = ArmStats::new(2, 5.0);
        s.record(1, 1.0);
        s.record(1, 2.0);
        s.record(1, 6.0);
        assert_eq!(s.means[0], 5.0);
        assert!((s.means[1] - 3.0).abs() < 1e-12);
        assert_eq!(s.total(), 3);
    }
}
