//! Every SAC knob with its default. The defaults are Stable-Baselines3's; per-environment
//! presets (TOML, as rl-baselines3-zoo keeps them) override some of them.

use crate::nn::AdamConfig;
use serde::{Deserialize, Serialize};

/// The entropy temperature α: fixed, or tuned toward a target entropy.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "snake_case")]
pub enum EntCoef {
    /// α is learned (as log α, by Adam) toward the target entropy, starting at `init`.
    Auto { init: f64 },
    /// α stays at this value.
    Fixed { value: f64 },
}

impl std::str::FromStr for EntCoef {
    type Err = String;

    /// `auto` (learned from 1), `auto_INIT` (learned from INIT) or a number (fixed).
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("{s:?} is not auto, auto_INIT or a number");
        let v = match s.strip_prefix("auto") {
            Some("") => return Ok(EntCoef::Auto { init: 1.0 }),
            Some(rest) => {
                let init: f64 = rest
                    .strip_prefix('_')
                    .ok_or_else(bad)?
                    .parse()
                    .map_err(|_| bad())?;
                EntCoef::Auto { init }
            }
            None => EntCoef::Fixed {
                value: s.parse().map_err(|_| bad())?,
            },
        };
        match v {
            EntCoef::Auto { init: x } | EntCoef::Fixed { value: x } if x.is_finite() && x > 0.0 => {
                Ok(v)
            }
            _ => Err(format!(
                "{s:?}: the temperature must be positive and finite"
            )),
        }
    }
}

/// SAC's hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    /// Adam learning rate for actor, critics and α.
    pub learning_rate: f64,
    pub batch_size: usize,
    /// Polyak coefficient: target ← (1 − τ)·target + τ·online.
    pub tau: f64,
    pub gamma: f64,
    /// Env steps of uniform random actions before learning starts.
    pub learning_starts: usize,
    /// Env steps between rounds of updates.
    pub train_freq: usize,
    /// Updates per round.
    pub gradient_steps: usize,
    /// Hidden layer widths of actor and critics.
    pub hidden: Vec<usize>,
    /// Replay capacity (FIFO eviction).
    pub buffer_size: usize,
    pub ent_coef: EntCoef,
    /// Target entropy; `None` means −dim(A) for boxes and `target_entropy_scale·ln n` for
    /// discrete actions.
    pub target_entropy: Option<f64>,
    /// Fraction of the maximum entropy ln n that discrete SAC aims for (when `target_entropy`
    /// is `None`). Default 0.5; the CartPole-v1 preset uses 0.3. Christodoulou (2019) aimed at
    /// 0.98·ln n and CleanRL's discrete SAC uses 0.89·ln n. What 0.3 and 0.89 gave on
    /// CartPole-v1 (one seed) is in `deploy/presets/CartPole-v1.toml`.
    pub target_entropy_scale: f64,
    /// Updates between Polyak updates of the target critics.
    pub target_update_interval: usize,
    /// The clamp on the policy's log σ.
    pub log_std_min: f32,
    pub log_std_max: f32,
    pub adam_beta1: f64,
    pub adam_beta2: f64,
    pub adam_eps: f64,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            learning_rate: 3e-4,
            batch_size: 256,
            tau: 0.005,
            gamma: 0.99,
            learning_starts: 100,
            train_freq: 1,
            gradient_steps: 1,
            hidden: vec![256, 256],
            buffer_size: 1_000_000,
            ent_coef: EntCoef::Auto { init: 1.0 },
            target_entropy: None,
            target_entropy_scale: 0.5,
            target_update_interval: 1,
            log_std_min: -20.0,
            log_std_max: 2.0,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
        }
    }
}

impl SacConfig {
    /// The Adam settings shared by every optimizer: plain Adam, no weight decay (as SB3).
    pub fn adam(&self) -> AdamConfig {
        AdamConfig {
            lr: self.learning_rate,
            beta1: self.adam_beta1,
            beta2: self.adam_beta2,
            eps: self.adam_eps,
            weight_decay: 0.0,
        }
    }

    /// Checks values a user could get wrong in a preset or on the command line.
    pub fn validate(&self) -> Result<(), crate::Invalid> {
        self.validate_problems().map_err(crate::Invalid)
    }

    fn validate_problems(&self) -> Result<(), String> {
        let bad = |what: &str| Err(format!("invalid SAC config: {what}"));
        if !(self.learning_rate > 0.0 && self.learning_rate.is_finite()) {
            return bad("learning_rate must be positive");
        }
        if self.batch_size == 0 {
            return bad("batch_size must be at least 1");
        }
        if !(0.0..=1.0).contains(&self.tau) {
            return bad("tau must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return bad("gamma must be in [0, 1]");
        }
        if self.train_freq == 0 || self.target_update_interval == 0 {
            return bad("train_freq and target_update_interval must be at least 1");
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return bad("hidden must list at least one positive width");
        }
        if self.buffer_size < self.batch_size {
            return bad("buffer_size must be at least batch_size");
        }
        match self.ent_coef {
            EntCoef::Auto { init } | EntCoef::Fixed { value: init }
                if init.is_nan() || init <= 0.0 =>
            {
                bad("ent_coef must be positive")
            }
            _ => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ent_coef_parses_auto_and_numbers() {
        assert_eq!("auto".parse(), Ok(EntCoef::Auto { init: 1.0 }));
        assert_eq!("auto_0.1".parse(), Ok(EntCoef::Auto { init: 0.1 }));
        assert_eq!("0.2".parse(), Ok(EntCoef::Fixed { value: 0.2 }));
        for bad in ["autox", "auto_", "-1", "0", "nan", "x"] {
            assert!(bad.parse::<EntCoef>().is_err(), "{bad}");
        }
    }
}
