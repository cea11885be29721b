//! Evaluation: episodes of the deterministic policy on fresh environments.

use maxent_core::env::{self, EnvError};
use maxent_core::rng::Rng;
use maxent_core::sac::{Sac, SacError};

/// Returns of evaluation episodes and their mean and (population) standard deviation.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalResult {
    pub returns: Vec<f64>,
    pub mean: f64,
    pub std: f64,
}

impl EvalResult {
    pub fn from_returns(returns: Vec<f64>) -> Self {
        let n = returns.len().max(1) as f64;
        let mean = returns.iter().sum::<f64>() / n;
        let std = (returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
        Self { returns, mean, std }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Sac(#[from] SacError),
}

/// Episodes of uniformly random actions (a box's bounds, or any of n discrete actions): the
/// "random" end of a normalized score `(score − random) / (expert − random)`.
pub fn evaluate_random(env_id: &str, episodes: usize, seed: u64) -> Result<EvalResult, EvalError> {
    let mut rng = Rng::seed(seed);
    let mut env = env::make(env_id)?;
    let space = env.action_space();
    let mut returns = Vec::with_capacity(episodes);
    for _ in 0..episodes {
        env.reset(&mut rng);
        let mut ret = 0.0;
        loop {
            let s = env.step(&space.sample(&mut rng))?;
            ret += s.reward as f64;
            if s.terminated || s.truncated {
                break;
            }
        }
        returns.push(ret);
    }
    Ok(EvalResult::from_returns(returns))
}

/// Runs `episodes` episodes of `env_id` with the deterministic policy; resets draw from `seed`.
pub fn evaluate(
    sac: &Sac,
    env_id: &str,
    episodes: usize,
    seed: u64,
) -> Result<EvalResult, EvalError> {
    let mut rng = Rng::seed(seed);
    let mut env = env::make(env_id)?;
    let mut returns = Vec::with_capacity(episodes);
    for _ in 0..episodes {
        let mut obs = env.reset(&mut rng);
        let mut ret = 0.0;
        loop {
            let a = sac.act(&obs, true, &mut rng)?;
            let s = env.step(&a)?;
            ret += s.reward as f64;
            obs = s.obs;
            if s.terminated || s.truncated {
                break;
            }
        }
        returns.push(ret);
    }
    Ok(EvalResult::from_returns(returns))
}
