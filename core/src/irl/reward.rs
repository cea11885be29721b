//! Reward models on features: linear `r(s,a) = θ·φ(s,a)` and a one-hidden-layer tanh MLP,
//! both with exact f64 gradients.
//!
//! The learner only needs the reward table and the vector–Jacobian product
//! `Σ_{s,a} w(s,a) ∂r(s,a)/∂ψ` ([`RewardModel::vjp`]): with `w = D_E − D_ψ` that is the
//! MaxEnt IRL gradient.

use super::features::Features;
use crate::rng::Rng;

/// A differentiable reward on a feature matrix.
pub trait RewardModel {
    /// The parameters `ψ`, flat.
    fn params(&self) -> &[f64];
    /// Replaces the parameters (same length as [`RewardModel::params`]).
    fn set_params(&mut self, params: &[f64]);
    /// The reward table `r[s * A + a]`, one value per feature row.
    fn rewards(&self, features: &Features) -> Vec<f64>;
    /// `Σ_i w_i ∂r_i/∂ψ` for weights `w` over feature rows.
    fn vjp(&self, features: &Features, weights: &[f64]) -> Vec<f64>;
}

/// `r = θ·φ`.
#[derive(Clone, Debug, PartialEq)]
pub struct LinearReward {
    /// `θ ∈ R^K`.
    pub theta: Vec<f64>,
}

impl LinearReward {
    /// `θ = 0` (the uniform policy's reward), the default start.
    pub fn zeros(dim: usize) -> Self {
        Self {
            theta: vec![0.0; dim],
        }
    }
}

impl RewardModel for LinearReward {
    fn params(&self) -> &[f64] {
        &self.theta
    }
    fn set_params(&mut self, params: &[f64]) {
        self.theta.copy_from_slice(params);
    }
    fn rewards(&self, f: &Features) -> Vec<f64> {
        (0..f.rows)
            .map(|i| f.row(i).iter().zip(&self.theta).map(|(x, t)| x * t).sum())
            .collect()
    }
    fn vjp(&self, f: &Features, w: &[f64]) -> Vec<f64> {
        f.expectation(w)
    }
}

/// `r(x) = w2·tanh(W1 x + b1) + b2` on features `x = φ(s,a)`. Parameters, flat:
/// `W1` (hidden × K, row-major), `b1` (hidden), `w2` (hidden), `b2` (1).
#[derive(Clone, Debug, PartialEq)]
pub struct MlpReward {
    /// Input dimension `K`.
    pub dim: usize,
    /// Hidden width.
    pub hidden: usize,
    /// The flat parameters.
    pub params: Vec<f64>,
}

impl MlpReward {
    /// Random init: `W1 ~ N(0, 1/K)`, `w2 ~ N(0, 1/hidden)`, biases 0, all draws from `rng`.
    pub fn new(dim: usize, hidden: usize, rng: &mut Rng) -> Self {
        let mut params = Vec::with_capacity(hidden * dim + 2 * hidden + 1);
        let s1 = 1.0 / (dim as f64).sqrt();
        params.extend((0..hidden * dim).map(|_| s1 * rng.normal()));
        params.extend(std::iter::repeat_n(0.0, hidden));
        let s2 = 1.0 / (hidden as f64).sqrt();
        params.extend((0..hidden).map(|_| s2 * rng.normal()));
        params.push(0.0);
        Self {
            dim,
            hidden,
            params,
        }
    }

    fn hidden_act(&self, x: &[f64], h: &mut [f64]) {
        let (w1, rest) = self.params.split_at(self.hidden * self.dim);
        for (j, hj) in h.iter_mut().enumerate() {
            let z: f64 = w1[j * self.dim..(j + 1) * self.dim]
                .iter()
                .zip(x)
                .map(|(w, x)| w * x)
                .sum::<f64>()
                + rest[j];
            *hj = z.tanh();
        }
    }
}

impl RewardModel for MlpReward {
    fn params(&self) -> &[f64] {
        &self.params
    }
    fn set_params(&mut self, params: &[f64]) {
        self.params.copy_from_slice(params);
    }
    fn rewards(&self, f: &Features) -> Vec<f64> {
        let nh = self.hidden;
        let w2 = &self.params[nh * self.dim + nh..nh * self.dim + 2 * nh];
        let b2 = self.params[nh * self.dim + 2 * nh];
        let mut h = vec![0.0; nh];
        (0..f.rows)
            .map(|i| {
                self.hidden_act(f.row(i), &mut h);
                h.iter().zip(w2).map(|(h, w)| h * w).sum::<f64>() + b2
            })
            .collect()
    }
    fn vjp(&self, f: &Features, weights: &[f64]) -> Vec<f64> {
        let (nh, k) = (self.hidden, self.dim);
        let w2_off = nh * k + nh;
        let mut g = vec![0.0; self.params.len()];
        let mut h = vec![0.0; nh];
        for (i, &wi) in weights.iter().enumerate().take(f.rows) {
            if wi == 0.0 {
                continue;
            }
            let x = f.row(i);
            self.hidden_act(x, &mut h);
            for j in 0..nh {
                // ∂r/∂w2_j = h_j; ∂r/∂z_j = w2_j (1 − h_j²).
                g[w2_off + j] += wi * h[j];
                let dz = wi * self.params[w2_off + j] * (1.0 - h[j] * h[j]);
                g[nh * k + j] += dz;
                for (gw, xv) in g[j * k..(j + 1) * k].iter_mut().zip(x) {
                    *gw += dz * xv;
                }
            }
            g[w2_off + nh] += wi;
        }
        g
    }
}
