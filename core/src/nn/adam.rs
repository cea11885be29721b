//! Adam (Kingma & Ba) as PyTorch implements it, with optional decoupled weight decay (AdamW,
//! Loshchilov & Hutter).
//!
//! The one Adam of the crate: SAC's networks and log α, the AIRL reward network, and the
//! tabular IRL learner all step with it. The rule is m and v moments, bias correction, ε
//! outside the square root, and — when `weight_decay > 0` — `θ ← (1 − lr·wd)·θ` before the
//! step, on the parameters chosen to decay (PyTorch's `AdamW` decays all; the reward network
//! decays its weights, not its biases). It is written once, per coordinate ([`first_moment`],
//! [`second_moment`], [`adam_param`]), and used by the fused f32 CPU kernels (`ops.rs`) and by
//! [`ScalarAdam`]; tensors elsewhere (another device, f64) run the same arithmetic as tensor ops.
//!
//! candle-nn's `AdamW` decays weights by 0.01 by default; SAC as Stable-Baselines3 runs it uses
//! plain Adam, so the default here is `weight_decay = 0`, plain Adam.

use super::ops::adam_step;
use candle_core::{bail, Result, Tensor};
use serde::{Deserialize, Serialize};
use std::ops::{Add, Div, Mul, Sub};

/// Adam's hyperparameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Decoupled weight decay: each step first scales a decaying parameter by `1 − lr·wd`
    /// (AdamW). 0, the default, is plain Adam.
    #[serde(default)]
    pub weight_decay: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            lr: 3e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            weight_decay: 0.0,
        }
    }
}

impl AdamConfig {
    /// The per-step scalars of step number `t` (1 for the first step).
    fn step_scalars(&self, t: u64) -> AdamStep<f64> {
        let bc1 = 1.0 - self.beta1.powi(t as i32);
        let bc2 = 1.0 - self.beta2.powi(t as i32);
        AdamStep {
            step: self.lr / bc1,
            inv_sqrt_bc2: 1.0 / bc2.sqrt(),
            eps: self.eps,
            decay: 1.0 - self.lr * self.weight_decay,
        }
    }
}

/// The scalars of one Adam step, bias corrections folded in: `θ ← decay·θ − step·m /
/// (sqrt(v)·inv_sqrt_bc2 + eps)` with `step = lr / (1 − β1ᵗ)`, `inv_sqrt_bc2 = 1 / sqrt(1 −
/// β2ᵗ)`, `decay = 1 − lr·wd` (1 for a parameter that does not decay).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct AdamStep<T> {
    pub step: T,
    pub inv_sqrt_bc2: T,
    pub eps: T,
    pub decay: T,
}

impl AdamStep<f64> {
    pub fn to_f32(self) -> AdamStep<f32> {
        AdamStep {
            step: self.step as f32,
            inv_sqrt_bc2: self.inv_sqrt_bc2 as f32,
            eps: self.eps as f32,
            decay: self.decay as f32,
        }
    }

    /// The same step for a parameter without weight decay.
    fn without_decay(self) -> Self {
        Self { decay: 1.0, ..self }
    }
}

/// f32 and f64, for the per-coordinate rule.
pub(crate) trait Real:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self>
{
    fn sqrt(self) -> Self;
}

impl Real for f32 {
    #[inline(always)]
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
}

impl Real for f64 {
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
}

/// `m ← β1·m + (1 − β1)·g`.
#[inline(always)]
pub(crate) fn first_moment<T: Real>(m: T, g: T, beta: T, one_minus_beta: T) -> T {
    beta * m + one_minus_beta * g
}

/// `v ← β2·v + (1 − β2)·g²`.
#[inline(always)]
pub(crate) fn second_moment<T: Real>(v: T, g: T, beta: T, one_minus_beta: T) -> T {
    beta * v + one_minus_beta * g * g
}

/// `θ ← decay·θ − step·m / (sqrt(v)·inv_sqrt_bc2 + eps)` (with the moments already updated).
#[inline(always)]
pub(crate) fn adam_param<T: Real>(p: T, m: T, v: T, s: &AdamStep<T>) -> T {
    s.decay * p - s.step * m / (v.sqrt() * s.inv_sqrt_bc2 + s.eps)
}

/// Adam state for a list of parameter tensors.
#[derive(Debug)]
pub struct Adam {
    pub config: AdamConfig,
    /// Steps taken so far (for bias correction).
    pub t: u64,
    pub m: Vec<Tensor>,
    pub v: Vec<Tensor>,
    /// Which parameters `config.weight_decay` applies to.
    decays: Vec<bool>,
}

impl Adam {
    /// Fresh state (zero moments) for parameters shaped like `params`; with
    /// `config.weight_decay > 0` every parameter decays (as PyTorch's `AdamW`).
    pub fn new(config: AdamConfig, params: &[&Tensor]) -> Result<Self> {
        Self::with_decay_mask(config, params, vec![true; params.len()])
    }

    /// Fresh state where only the parameters with `decays[i]` take the weight decay, e.g.
    /// weights but not biases ([`super::Mlp::weight_mask`]).
    pub fn with_decay_mask(
        config: AdamConfig,
        params: &[&Tensor],
        decays: Vec<bool>,
    ) -> Result<Self> {
        if decays.len() != params.len() {
            bail!(
                "adam: a decay mask of {} for {} params",
                decays.len(),
                params.len()
            );
        }
        Ok(Self {
            config,
            t: 0,
            m: params
                .iter()
                .map(|p| p.zeros_like())
                .collect::<Result<_>>()?,
            v: params
                .iter()
                .map(|p| p.zeros_like())
                .collect::<Result<_>>()?,
            decays,
        })
    }

    /// A deep copy (moments with their own storage: the steps update them in place).
    pub fn deep_clone(&self) -> Result<Self> {
        let copy = |ts: &[Tensor]| ts.iter().map(Tensor::copy).collect::<Result<Vec<_>>>();
        Ok(Self {
            config: self.config,
            t: self.t,
            m: copy(&self.m)?,
            v: copy(&self.v)?,
            decays: self.decays.clone(),
        })
    }

    /// One step: `params[i] ← decay·params[i] − lr·m̂ / (sqrt(v̂) + ε)` with `grads[i]`.
    pub fn step(&mut self, params: Vec<&mut Tensor>, grads: &[Tensor]) -> Result<()> {
        if params.len() != grads.len() || params.len() != self.m.len() {
            bail!(
                "adam: {} params, {} grads, {} moments",
                params.len(),
                grads.len(),
                self.m.len()
            );
        }
        self.t += 1;
        let c = self.config;
        let step = c.step_scalars(self.t);
        for (i, p) in params.into_iter().enumerate() {
            let s = if self.decays[i] {
                step
            } else {
                step.without_decay()
            };
            let (m, v) = (&mut self.m[i], &mut self.v[i]);
            adam_step(p, m, v, &grads[i], (c.beta1, c.beta2), s)?;
        }
        Ok(())
    }
}

/// Adam for one scalar parameter (SAC's log α), in f64 on the host, by the same rule.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ScalarAdam {
    pub t: u64,
    pub m: f64,
    pub v: f64,
}

impl ScalarAdam {
    /// Returns the updated parameter.
    pub fn step(&mut self, c: &AdamConfig, param: f64, grad: f64) -> f64 {
        self.t += 1;
        self.m = first_moment(self.m, grad, c.beta1, 1.0 - c.beta1);
        self.v = second_moment(self.v, grad, c.beta2, 1.0 - c.beta2);
        adam_param(param, self.m, self.v, &c.step_scalars(self.t))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    /// PyTorch's update rule written out by hand (`torch.optim.AdamW`; plain Adam at wd = 0).
    fn reference(c: &AdamConfig, p0: f64, grads: &[f64], decays: bool) -> f64 {
        let (mut p, mut m, mut v) = (p0, 0.0, 0.0);
        for (t, &g) in grads.iter().enumerate() {
            let t = t as i32 + 1;
            if decays {
                p *= 1.0 - c.lr * c.weight_decay;
            }
            m = c.beta1 * m + (1.0 - c.beta1) * g;
            v = c.beta2 * v + (1.0 - c.beta2) * g * g;
            let m_hat = m / (1.0 - c.beta1.powi(t));
            let v_hat = v / (1.0 - c.beta2.powi(t));
            p -= c.lr * m_hat / (v_hat.sqrt() + c.eps);
        }
        p
    }

    /// Two steps of the tensor Adam (fused f32 kernels, and the f64 tensor-op path) and of
    /// `ScalarAdam` against the reference.
    #[test]
    fn matches_the_reference_update() {
        let d = Device::Cpu;
        let cfg = AdamConfig {
            lr: 0.1,
            ..Default::default()
        };
        let p0 = [1.0f64, -2.0];
        let grads = [[0.5f64, -1.0], [0.1, 3.0]];
        for dtype in [DType::F32, DType::F64] {
            let mut p = Tensor::new(&p0, &d).unwrap().to_dtype(dtype).unwrap();
            let mut opt = Adam::new(cfg, &[&p]).unwrap();
            for g in &grads {
                let g = Tensor::new(g, &d).unwrap().to_dtype(dtype).unwrap();
                opt.step(vec![&mut p], std::slice::from_ref(&g)).unwrap();
            }
            let got = p.to_dtype(DType::F64).unwrap().to_vec1::<f64>().unwrap();
            let tol = if dtype == DType::F32 { 1e-5 } else { 1e-12 };
            for i in 0..2 {
                let want = reference(&cfg, p0[i], &[grads[0][i], grads[1][i]], true);
                assert!((got[i] - want).abs() < tol, "{dtype:?}: {got:?} vs {want}");
            }
        }
        let mut s = ScalarAdam::default();
        let mut x = p0[1];
        for g in &grads {
            x = s.step(&cfg, x, g[1]);
        }
        assert!((x - reference(&cfg, p0[1], &[-1.0, 3.0], true)).abs() < 1e-12);
        // The first step of Adam moves every coordinate by lr·sign(g).
        let mut first = ScalarAdam::default();
        assert!((first.step(&cfg, 0.0, 0.3) + 0.1).abs() < 1e-6);
    }

    /// AdamW: decoupled decay on the masked parameters only.
    #[test]
    fn weight_decay_applies_to_the_masked_parameters() {
        let d = Device::Cpu;
        let cfg = AdamConfig {
            lr: 0.01,
            weight_decay: 5.0,
            ..Default::default()
        };
        let grads = [0.3f64, -0.2, 0.1];
        for dtype in [DType::F32, DType::F64] {
            let mut w = Tensor::new(&[2.0f64], &d).unwrap().to_dtype(dtype).unwrap();
            let mut b = w.copy().unwrap();
            let mut opt = Adam::with_decay_mask(cfg, &[&w, &b], vec![true, false]).unwrap();
            for &g in &grads {
                let g = Tensor::new(&[g], &d).unwrap().to_dtype(dtype).unwrap();
                opt.step(vec![&mut w, &mut b], &[g.clone(), g]).unwrap();
            }
            let host = |t: &Tensor| t.to_dtype(DType::F64).unwrap().to_vec1::<f64>().unwrap()[0];
            let (want_w, want_b) = (
                reference(&cfg, 2.0, &grads, true),
                reference(&cfg, 2.0, &grads, false),
            );
            assert!((host(&w) - want_w).abs() < 1e-5, "{dtype:?}");
            assert!((host(&b) - want_b).abs() < 1e-5, "{dtype:?}");
            assert!(want_b - want_w > 0.2, "decay visible: {want_w} vs {want_b}");
        }
        // wd = 0 is plain Adam whatever the mask says.
        let plain = AdamConfig::default();
        assert_eq!(
            reference(&plain, 2.0, &grads, true),
            reference(&plain, 2.0, &grads, false)
        );
    }

    #[test]
    fn mismatched_lengths_are_an_error() {
        let d = Device::Cpu;
        let mut p = Tensor::new(&[1.0f32], &d).unwrap();
        let mut opt = Adam::new(AdamConfig::default(), &[&p]).unwrap();
        assert!(opt.step(vec![&mut p], &[]).is_err());
        assert!(Adam::with_decay_mask(AdamConfig::default(), &[&p], vec![]).is_err());
    }
}
