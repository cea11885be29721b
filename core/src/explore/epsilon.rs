//! ε-greedy: ε schedules (constant, linear decay, exponential decay), the ε-greedy action
//! choice actors use on Q-values, and the sample-average ε-greedy bandit [`Strategy`].

use serde::{Deserialize, Serialize};

use super::{argmax_random_tie, ArmStats, Strategy};
use crate::rng::Rng;

/// ε as a function of the step count `t` (0-based: `value(0)` is ε before the first step).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EpsilonSchedule {
    /// ε fixed for all t.
    Constant {
        /// The exploration probability.
        epsilon: f64,
    },
    /// ε goes linearly from `start` at t = 0 to `end` at t = `steps`, then stays at `end`.
    Linear {
        /// ε at t = 0.
        start: f64,
        /// ε from t = `steps` on.
        end: f64,
        /// Length of the ramp, in steps.
        steps: u64,
    },
    /// ε(t) = end + (start − end)·decayᵗ, decaying geometrically towards `end`.
    Exponential {
        /// ε at t = 0.
        start: f64,
        /// The limit as t → ∞.
        end: f64,
        /// The per-step factor applied to (ε − end), in (0, 1].
        decay: f64,
    },
}

impl EpsilonSchedule {
    /// A constant schedule.
    pub fn constant(epsilon: f64) -> Self {
        Self::Constant { epsilon }
    }

    /// ε at step `t`.
    pub fn value(&self, t: u64) -> f64 {
        match *self {
            Self::Constant { epsilon } => epsilon,
            Self::Linear { start, end, steps } => {
                if t >= steps {
                    end
                } else {
                    start + (end - start) * (t as f64 / steps as f64)
                }
            }
            Self::Exponential { start, end, decay } => {
                // powi would overflow its i32 exponent for long runs; powf is exact enough.
                end + (start - end) * decay.powf(t as f64)
            }
        }
    }

    /// Checks that every ε the schedule can produce lies in [0, 1].
    pub fn validate(&self) -> Result<(), crate::Invalid> {
        self.validate_problems().map_err(crate::Invalid)
    }

    fn validate_problems(&self) -> Result<(), String> {
        let in_unit = |name: &str, v: f64| {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(format!("{name} = {v} is not a probability in [0, 1]"))
            }
        };
        match *self {
            Self::Constant { epsilon } => in_unit("epsilon", epsilon),
            Self::Linear { start, end, .. } => {
                in_unit("start", start)?;
                in_unit("end", end)
            }
            Self::Exponential { start, end, decay } => {
                in_unit("start", start)?;
                in_unit("end", end)?;
                if decay > 0.0 && decay <= 1.0 {
                    Ok(())
                } else {
                    Err(format!("decay = {decay} must be in (0, 1]"))
                }
            }
        }
    }
}

/// The ε-greedy choice over `values`: with probability `epsilon` a uniformly random index
/// (which may be the greedy one), otherwise the argmax with ties broken at random.
pub fn epsilon_greedy(values: &[f64], epsilon: f64, rng: &mut Rng) -> usize {
    assert!(!values.is_empty(), "epsilon_greedy over no actions");
    if epsilon > 0.0 && rng.uniform() < epsilon {
        rng.below(values.len())
    } else {
        argmax_random_tie(values, rng)
    }
}

/// The sample-average ε-greedy bandit (Sutton & Barto §2.2–2.4): estimates start at
/// `initial` (0 in the testbed, large for optimistic initial values), each is replaced by the
/// sample mean of its arm's rewards, and ε follows a schedule in the number of pulls.
/// ε = 0 is the greedy strategy.
#[derive(Clone, Debug)]
pub struct EpsilonGreedy {
    stats: ArmStats,
    schedule: EpsilonSchedule,
}

impl EpsilonGreedy {
    /// ε-greedy over `n_arms` arms, estimates starting at `initial`.
    pub fn new(n_arms: usize, schedule: EpsilonSchedule, initial: f64) -> Self {
        Self {
            stats: ArmStats::new(n_arms, initial),
            schedule,
        }
    }

    /// The greedy strategy (ε = 0).
    pub fn greedy(n_arms: usize, initial: f64) -> Self {
        Self::new(n_arms, EpsilonSchedule::constant(0.0), initial)
    }

    /// ε for the next pull.
    pub fn current_epsilon(&self) -> f64 {
        self.schedule.value(self.stats.total())
    }

    /// Pulls per arm so far.
    pub fn counts(&self) -> &[u64] {
        &self.stats.counts
    }
}

impl Strategy for EpsilonGreedy {
    fn n_arms(&self) -> usize {
        self.stats.counts.len()
    }

    fn select(&mut self, rng: &mut Rng) -> usize {
        epsilon_greedy(&self.stats.means, self.current_epsilon(), rng)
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
    fn schedules() {
        let c = EpsilonSchedule::constant(0.3);
        assert_eq!(c.value(0), 0.3);
        assert_eq!(c.value(1_000_000), 0.3);

        let l = EpsilonSchedule::Linear {
            start: 1.0,
            end: 0.1,
            steps: 100,
        };
        assert_eq!(l.value(0), 1.0);
        assert!((l.value(50) - 0.55).abs() < 1e-12);
        assert!((l.value(100) - 0.1).abs() < 1e-12);
        assert_eq!(l.value(10_000), 0.1);

        let e = EpsilonSchedule::Exponential {
            start: 1.0,
            end: 0.05,
            decay: 0.99,
        };
        assert_eq!(e.value(0), 1.0);
        assert!((e.value(1) - (0.05 + 0.95 * 0.99)).abs() < 1e-12);
        assert!((e.value(100) - (0.05 + 0.95 * 0.99f64.powi(100))).abs() < 1e-12);
        assert!((e.value(u64::MAX) - 0.05).abs() < 1e-12);
        for t in 0..500 {
            assert!(e.value(t + 1) <= e.value(t));
        }
    }

    #[test]
    fn validation() {
        assert!(EpsilonSchedule::constant(0.1).validate().is_ok());
        assert!(EpsilonSchedule::constant(1.5).validate().is_err());
        assert!(EpsilonSchedule::Exponential {
            start: 1.0,
            end: 0.0,
            decay: 0.0
        }
        .validate()
        .is_err());
        assert!(EpsilonSchedule::Linear {
            start: -0.1,
            end: 0.0,
            steps: 3
        }
        .validate()
        .is_err());
    }

    #[test]
    fn epsilon_greedy_frequencies() {
        // ε = 0.2 over 4 actions: the greedy one is picked 0.8 + 0.2/4 = 85% of the time.
        let mut rng = Rng::seed(5);
        let q = [0.0, 1.0, 0.5, -1.0];
        let n = 100_000;
        let hits = (0..n)
            .filter(|_| epsilon_greedy(&q, 0.2, &mut rng) == 1)
            .count();
        let frac = hits as f64 / n as f64;
        assert!((frac - 0.85).abs() < 0.005, "{frac}");
        // ε = 0 never explores.
        assert!((0..1000).all(|_| epsilon_greedy(&q, 0.0, &mut rng) == 1));
    }

    #[test]
    fn strategy_tracks_sample_means_and_decays() {
        let sched = EpsilonSchedule::Linear {
            start: 1.0,
            end: 0.0,
            steps: 4,
        };
        let mut s = EpsilonGreedy::new(3, sched, 0.0);
        assert_eq!(s.current_epsilon(), 1.0);
        s.update(2, 1.0);
        s.update(2, 3.0);
        assert_eq!(s.current_epsilon(), 0.5);
        s.update(0, -1.0);
        s.update(0, -1.0);
        assert_eq!(s.current_epsilon(), 0.0);
        assert_eq!(s.estimates(), vec![-1.0, 0.0, 2.0]);
        assert_eq!(s.counts(), &[2, 0, 2]);
        let mut rng = Rng::seed(0);
        assert!((0..100).all(|_| s.select(&mut rng) == 2));
    }
}
