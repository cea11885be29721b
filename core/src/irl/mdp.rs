//! Tabular MDPs: dense transition tables, a gridworld with slip probability and random MDPs.
//!
//! Rewards are not part of the MDP: they come from a reward model on features (see
//! [`super::reward`]), as a table `r[s * A + a]`.

use super::{invalid, Result};
use crate::rng::Rng;

/// A finite MDP without reward: `n_states` states, `n_actions` actions, transition
/// probabilities and an initial-state distribution.
#[derive(Clone, Debug, PartialEq)]
pub struct TabularMdp {
    /// Number of states `S`.
    pub n_states: usize,
    /// Number of actions `A`.
    pub n_actions: usize,
    /// `P(s'|s,a)` at index `(s * A + a) * S + s'`; every row sums to 1.
    pub transitions: Vec<f64>,
    /// `p0(s)`, sums to 1.
    pub initial: Vec<f64>,
}

/// Gridworld actions, in index order.
pub const GRID_ACTIONS: [&str; 5] = ["up", "down", "left", "right", "stay"];

impl TabularMdp {
    /// Checks shapes and that every distribution sums to 1 (within 1e-9) with no negative
    /// entries.
    pub fn new(
        n_states: usize,
        n_actions: usize,
        transitions: Vec<f64>,
        initial: Vec<f64>,
    ) -> Result<Self> {
        if n_states == 0 || n_actions == 0 {
            return invalid("an MDP needs at least one state and one action");
        }
        if transitions.len() != n_states * n_actions * n_states {
            return invalid(format!(
                "transition table has {} entries, expected S*A*S = {}",
                transitions.len(),
                n_states * n_actions * n_states
            ));
        }
        if initial.len() != n_states {
            return invalid(format!(
                "initial distribution has {} entries, expected {n_states}",
                initial.len()
            ));
        }
        let ok = |row: &[f64]| {
            row.iter().all(|&p| p.is_finite() && p >= 0.0)
                && (row.iter().sum::<f64>() - 1.0).abs() < 1e-9
        };
        if !transitions.chunks(n_states).all(ok) {
            return invalid("every transition row P(.|s,a) must be a probability distribution");
        }
        if !ok(&initial) {
            return invalid("the initial distribution must be a probability distribution");
        }
        Ok(Self {
            n_states,
            n_actions,
            transitions,
            initial,
        })
    }

    /// The row `P(.|s,a)`.
    pub fn next_dist(&self, s: usize, a: usize) -> &[f64] {
        let i = (s * self.n_actions + a) * self.n_states;
        &self.transitions[i..i + self.n_states]
    }

    /// Whether every transition is deterministic (each row has a single 1).
    pub fn is_deterministic(&self) -> bool {
        self.transitions
            .chunks(self.n_states)
            .all(|row| row.iter().filter(|&&p| p > 0.0).count() == 1)
    }

    /// A `size × size` gridworld; state `s = row * size + col`, actions [`GRID_ACTIONS`]
    /// (up, down, left, right, stay). A move off the grid stays in place. With probability
    /// `slip` the intended action is replaced by one drawn uniformly from all five actions
    /// (so the intended move happens with probability `1 − slip + slip/5`). The initial
    /// distribution is uniform over all cells, which makes every state's reward matter.
    pub fn gridworld(size: usize, slip: f64) -> Result<Self> {
        if size == 0 {
            return invalid("gridworld size must be at least 1");
        }
        if !(0.0..=1.0).contains(&slip) {
            return invalid(format!("slip probability must be in [0, 1], got {slip}"));
        }
        let n = size * size;
        let na = GRID_ACTIONS.len();
        let moved = |s: usize, a: usize| -> usize {
            let (r, c) = (s / size, s % size);
            let (r2, c2) = match a {
                0 if r > 0 => (r - 1, c),
                1 if r + 1 < size => (r + 1, c),
                2 if c > 0 => (r, c - 1),
                3 if c + 1 < size => (r, c + 1),
                _ => (r, c),
            };
            r2 * size + c2
        };
        let mut p = vec![0.0; n * na * n];
        for s in 0..n {
            for a in 0..na {
                let row = &mut p[(s * na + a) * n..(s * na + a + 1) * n];
                row[moved(s, a)] += 1.0 - slip;
                for b in 0..na {
                    row[moved(s, b)] += slip / na as f64;
                }
            }
        }
        Self::new(n, na, p, vec![1.0 / n as f64; n])
    }

    /// A random MDP: each `(s, a)` moves to `branching` successors drawn uniformly (with
    /// replacement, so possibly fewer distinct ones) with weights uniform in (0, 1]
    /// normalised; the initial distribution has uniform (0, 1] weights normalised.
    pub fn random(
        n_states: usize,
        n_actions: usize,
        branching: usize,
        rng: &mut Rng,
    ) -> Result<Self> {
        if n_states == 0 || n_actions == 0 || branching == 0 {
            return invalid("a random MDP needs states, actions and branching all ≥ 1");
        }
        let mut p = vec![0.0; n_states * n_actions * n_states];
        for row in p.chunks_mut(n_states) {
            for _ in 0..branching {
                row[rng.below(n_states)] += 1.0 - rng.uniform();
            }
            let z: f64 = row.iter().sum();
            row.iter_mut().for_each(|x| *x /= z);
        }
        let mut p0: Vec<f64> = (0..n_states).map(|_| 1.0 - rng.uniform()).collect();
        let z: f64 = p0.iter().sum();
        p0.iter_mut().for_each(|x| *x /= z);
        Self::new(n_states, n_actions, p, p0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gridworld_moves_and_slips() {
        let g = TabularMdp::gridworld(3, 0.2).unwrap();
        assert_eq!((g.n_states, g.n_actions), (9, 5));
        // From the centre (4), "up" reaches 1 with 1 − 0.2 + 0.2/5.
        assert!((g.next_dist(4, 0)[1] - 0.84).abs() < 1e-12);
        assert!((g.next_dist(4, 0)[7] - 0.04).abs() < 1e-12);
        // From the corner (0), "up" and "left" bump into walls: stay.
        assert!((g.next_dist(0, 0)[0] - (0.8 + 3.0 * 0.04)).abs() < 1e-12);
        assert!(TabularMdp::gridworld(3, 0.0).unwrap().is_deterministic());
        assert!(!g.is_deterministic());
    }

    #[test]
    fn random_mdps_are_valid() {
        let mut rng = Rng::seed(1);
        let m = TabularMdp::random(7, 3, 2, &mut rng).unwrap();
        assert!(TabularMdp::new(7, 3, m.transitions.clone(), m.initial.clone()).is_ok());
        assert!(TabularMdp::new(7, 3, vec![0.0; 7 * 3 * 7], m.initial).is_err());
    }
}
