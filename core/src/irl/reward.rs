//! Reward models on features: linear `r(s,a) = θ·φ(s,a)` and a one-hidden-layer tanh MLP
//! (the crate's [`Mlp`] in f64), both with exact f64 gradients.
//!
//! The learner only needs the reward table and the vector–Jacobian product
//! `Σ_{s,a} w(s,a) ∂r(s,a)/∂ψ` ([`RewardModel::vjp`]): with `w = D_E − D_ψ` that is the
//! MaxEnt IRL gradient. For the MLP that product is [`Mlp::backward`] with `w` as the output
//! gradient.

use super::features::Features;
use crate::nn::{flatten_grads, Activation, Init, Linear, Mlp};
use crate::rng::Rng;
use candle_core::{DType, Device, Tensor};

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

/// `r(x) = w2·tanh(W1 x + b1) + b2` on features `x = φ(s,a)`: an [`Mlp`] `K → hidden → 1`
/// with tanh, in f64 on the CPU. Parameters, flat, in PyTorch's layout: `W1` (hidden × K,
/// row-major), `b1` (hidden), `w2` (hidden), `b2` (1).
///
/// The features must have `dim` columns and a `vjp`'s weights one value per feature row;
/// anything else is a programming error and panics.
#[derive(Clone, Debug, PartialEq)]
pub struct MlpReward {
    /// Input dimension `K`.
    pub dim: usize,
    /// Hidden width.
    pub hidden: usize,
    /// The flat parameters.
    pub params: Vec<f64>,
}

/// Unwraps a tensor result of [`MlpReward`], whose shapes are checked before any tensor op.
fn checked<T>(r: candle_core::Result<T>) -> T {
    r.expect("MlpReward: f64 CPU tensor operation on checked shapes")
}

/// `(W (in, out), b)` pairs flattened in PyTorch's layout: `W` as `(out, in)` row-major, then `b`.
fn flatten_torch_layout(pairs: &[(&Tensor, &Tensor)]) -> candle_core::Result<Vec<f64>> {
    let mut flat = Vec::new();
    for (w, b) in pairs {
        flat.extend(w.t()?.contiguous()?.flatten_all()?.to_vec1::<f64>()?);
        flat.extend(b.to_vec1::<f64>()?);
    }
    Ok(flat)
}

impl MlpReward {
    /// Random init ([`Init::LecunNormal`]): `W1 ~ N(0, 1/K)`, `w2 ~ N(0, 1/hidden)`, biases 0,
    /// all draws from `rng`.
    pub fn new(dim: usize, hidden: usize, rng: &mut Rng) -> Self {
        let mlp = checked(Mlp::with_init(
            &[dim, hidden, 1],
            Activation::Tanh,
            Init::LecunNormal,
            DType::F64,
            rng,
            &Device::Cpu,
        ));
        let pairs: Vec<_> = mlp.layers.iter().map(|l| (&l.w, &l.b)).collect();
        Self {
            dim,
            hidden,
            params: checked(flatten_torch_layout(&pairs)),
        }
    }

    /// The network of the current parameters.
    fn mlp(&self) -> candle_core::Result<Mlp> {
        let (k, h, p) = (self.dim, self.hidden, &self.params);
        let dev = &Device::Cpu;
        let first = Linear::from_torch(
            &Tensor::from_slice(&p[..h * k], (h, k), dev)?,
            &Tensor::from_slice(&p[h * k..h * k + h], h, dev)?,
        )?;
        let second = Linear::from_torch(
            &Tensor::from_slice(&p[h * k + h..h * k + 2 * h], (1, h), dev)?,
            &Tensor::from_slice(&p[h * k + 2 * h..], 1, dev)?,
        )?;
        Mlp::from_layers(vec![first, second], Activation::Tanh)
    }

    /// The feature matrix as a `(rows, K)` tensor.
    fn inputs(&self, f: &Features) -> candle_core::Result<Tensor> {
        assert_eq!(
            f.dim, self.dim,
            "features of dimension {} for an MLP reward on {}",
            f.dim, self.dim
        );
        Tensor::from_slice(&f.phi, (f.rows, f.dim), &Device::Cpu)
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
        let r = self.mlp().and_then(|m| m.forward(&self.inputs(f)?));
        checked(r.and_then(|r| r.flatten_all()?.to_vec1::<f64>()))
    }
    fn vjp(&self, f: &Features, weights: &[f64]) -> Vec<f64> {
        assert_eq!(weights.len(), f.rows, "one vjp weight per feature row");
        let g = || -> candle_core::Result<Vec<f64>> {
            let mlp = self.mlp()?;
            let (_, cache) = mlp.forward_cached(&self.inputs(f)?)?;
            let dout = Tensor::from_slice(weights, (f.rows, 1), &Device::Cpu)?;
            let (grads, _) = mlp.backward(&cache, &dout, true, false)?;
            let grads = flatten_grads(grads);
            flatten_torch_layout(&[(&grads[0], &grads[1]), (&grads[2], &grads[3])])
        };
        checked(g())
    }
}
