//! Feature matrices `φ(s,a) ∈ R^K` and feature expectations `μ = Σ_{s,a} D(s,a) φ(s,a)`.

use super::{invalid, Result};

/// A dense feature matrix with one row per state-action pair (`s * A + a`).
#[derive(Clone, Debug, PartialEq)]
pub struct Features {
    /// Number of rows, `S * A`.
    pub rows: usize,
    /// Feature dimension `K`.
    pub dim: usize,
    /// Row-major `φ[(s * A + a) * K + k]`.
    pub phi: Vec<f64>,
}

impl Features {
    /// A feature matrix from rows × dim values.
    pub fn new(rows: usize, dim: usize, phi: Vec<f64>) -> Result<Self> {
        if rows == 0 || dim == 0 || phi.len() != rows * dim {
            return invalid(format!(
                "feature matrix must be rows×dim = {rows}×{dim} with both positive, got {} values",
                phi.len()
            ));
        }
        Ok(Self { rows, dim, phi })
    }

    /// One-hot state features: `φ(s,a) = e_s` (`K = S`), so a linear reward is a reward on
    /// states, `r(s,a) = θ_s`, the same for every action.
    pub fn one_hot_states(n_states: usize, n_actions: usize) -> Self {
        let rows = n_states * n_actions;
        let mut phi = vec![0.0; rows * n_states];
        for s in 0..n_states {
            for a in 0..n_actions {
                phi[(s * n_actions + a) * n_states + s] = 1.0;
            }
        }
        Self {
            rows,
            dim: n_states,
            phi,
        }
    }

    /// Row `i`.
    pub fn row(&self, i: usize) -> &[f64] {
        &self.phi[i * self.dim..(i + 1) * self.dim]
    }

    /// `μ_k = Σ_i w_i φ_{ik}` for weights `w` over rows (an occupancy `D(s,a)`).
    pub fn expectation(&self, weights: &[f64]) -> Vec<f64> {
        let mut mu = vec![0.0; self.dim];
        for (i, &w) in weights.iter().enumerate().take(self.rows) {
            if w != 0.0 {
                for (m, f) in mu.iter_mut().zip(self.row(i)) {
                    *m += w * f;
                }
            }
        }
        mu
    }
}
