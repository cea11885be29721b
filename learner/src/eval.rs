//! Evaluation: episodes of the deterministic policy on fresh environments.

use maxent_core::env::{self, EnvError};
use maxent_core::rng::Rng;
use maxent_core::sac::{Sac, SacError};

/// The evaluation episodes' seed is the run's seed plus this, so they never share a stream
/// with training (the run's seed itself and its forks).
pub const EVAL_SEED_OFFSET: u64 = 1_000_003;

/// The seed of the evaluation episodes of a run seeded with `seed`.
pub fn eval_seed(seed: u64) -> u64 {
    seed.wrapping_add(EVAL_SEED_OFFSET)
}

/// Returns of evaluation episodes and their mean and (population) standard deviation.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalResult {
    pub returns: Vec<f64>,
    /// Steps of each episode.
    pub lengths: Vec<usize>,
    pub mean: f64,
    pub std: f64,
    /// Mean episode length (SB3's `eval/mean_ep_length`).
    pub mean_length: f64,
}

impl EvalResult {
    pub fn new(returns: Vec<f64>, lengths: Vec<usize>) -> Self {
        let n = returns.len().max(1) as f64;
        let mean = returns.iter().sum::<f64>() / n;
        let std = (returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
        let mean_length = lengths.iter().sum::<usize>() as f64 / lengths.len().max(1) as f64;
        Self {
            returns,
            lengths,
            mean,
            std,
            mean_length,
        }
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
    let mut lengths = Vec::with_capacity(episodes);
    for _ in 0..episodes {
        env.reset(&mut rng);
        let (mut ret, mut len) = (0.0, 0);
        loop {
            let s = env.step(&space.sample(&mut rng))?;
            ret += s.reward as f64;
            len += 1;
            if s.terminated || s.truncated {
                break;
            }
        }
        returns.push(ret);
        lengths.push(len);
    }
    Ok(EvalResult::new(returns, lengths))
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
    let mut lengths = Vec::with_capacity(episodes);
    for _ in 0..episodes {
        let mut obs = env.reset(&mut rng);
        let (mut ret, mut len) = (0.0, 0);
        loop {
            let a = sac.act(&obs, true, &mut rng)?;
            let s = env.step(&a)?;
            ret += s.reward as f64;
            len += 1;
            obs = s.obs;
            if s.terminated || s.truncated {
                break;
            }
        }
        returns.push(ret);
        lengths.push(len);
    }
    Ok(EvalResult::new(returns, lengths))
}
