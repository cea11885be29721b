//! Adam (Kingma & Ba) as PyTorch implements it, without weight decay.
//!
//! candle-nn's `AdamW` decays weights by 0.01 by default; SAC as Stable-Baselines3 runs it uses
//! plain Adam, so this is plain Adam: m and v moments, bias correction, ε outside the square root.

use super::ops::{adam_apply, adam_moments};
use candle_core::{bail, Result, Tensor};
use serde::{Deserialize, Serialize};

/// Adam's hyperparameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            lr: 3e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// Adam state for a list of parameter tensors.
#[derive(Debug)]
pub struct Adam {
    pub config: AdamConfig,
    /// Steps taken so far (for bias correction).
    pub t: u64,
    pub m: Vec<Tensor>,
    pub v: Vec<Tensor>,
}

impl Adam {
    /// Fresh state (zero moments) for parameters shaped like `params`.
    pub fn new(config: AdamConfig, params: &[&Tensor]) -> Result<Self> {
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
        })
    }

    /// One step: `params[i] -= lr·m̂ / (sqrt(v̂) + ε)` with `grads[i]`.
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
        let bc1 = 1.0 - c.beta1.powi(self.t as i32);
        let bc2 = 1.0 - c.beta2.powi(self.t as i32);
        let step = (c.lr / bc1) as f32;
        let inv_sqrt_bc2 = (1.0 / bc2.sqrt()) as f32;
        for (i, p) in params.into_iter().enumerate() {
            let (m, v) = (&mut self.m[i], &mut self.v[i]);
            adam_moments(m, v, &grads[i], c.beta1 as f32, c.beta2 as f32)?;
            adam_apply(p, m, v, step, inv_sqrt_bc2, c.eps as f32)?;
        }
        Ok(())
    }
}

/// Adam for one scalar parameter (SAC's log α), in f64 on the host.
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
        self.m = c.beta1 * self.m + (1.0 - c.beta1) * grad;
        self.v = c.beta2 * self.v + (1.0 - c.beta2) * grad * grad;
        let bc1 = 1.0 - c.beta1.powi(self.t as i32);
        let bc2 = 1.0 - c.beta2.powi(self.t as i32);
        param - c.lr / bc1 * self.m / ((self.v / bc2).sqrt() + c.eps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    /// Two steps against PyTorch's update rule written out by hand.
    #[test]
    fn matches_the_reference_update() {
        let d = Device::Cpu;
        let cfg = AdamConfig {
            lr: 0.1,
            ..Default::default()
        };
        let mut p = Tensor::new(&[1.0f32, -2.0], &d).unwrap();
        let mut opt = Adam::new(cfg, &[&p]).unwrap();
        let g1 = Tensor::new(&[0.5f32, -1.0], &d).unwrap();
        let g2 = Tensor::new(&[0.1f32, 3.0], &d).unwrap();
        opt.step(vec![&mut p], std::slice::from_ref(&g1)).unwrap();
        opt.step(vec![&mut p], std::slice::from_ref(&g2)).unwrap();
        let got = p.to_vec1::<f32>().unwrap();

        let mut want = [1.0f64, -2.0];
        let mut s = [ScalarAdam::default(); 2];
        for g in [[0.5, -1.0], [0.1, 3.0]] {
            for i in 0..2 {
                want[i] = s[i].step(&cfg, want[i], g[i]);
            }
        }
        // The first step of Adam moves every coordinate by lr·sign(g).
        for i in 0..2 {
            assert!(
                (got[i] as f64 - want[i]).abs() < 1e-5,
                "{got:?} vs {want:?}"
            );
        }
        let mut first = ScalarAdam::default();
        assert!((first.step(&cfg, 0.0, 0.3) + 0.1).abs() < 1e-6);
    }

    #[test]
    fn mismatched_lengths_are_an_error() {
        let d = Device::Cpu;
        let mut p = Tensor::new(&[1.0f32], &d).unwrap();
        let mut opt = Adam::new(AdamConfig::default(), &[&p]).unwrap();
        assert!(opt.step(vec![&mut p], &[]).is_err());
    }
}
