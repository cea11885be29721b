//! Evaluation: episodes of the deterministic policy, one per copy of the env, stepped together.

use maxent_core::env::{EnvError, VecEnv};
use maxent_core::rng::Rng;
use maxent_core::sac::{Sac, SacError};
use maxent_core::space::Space;
use maxent_proto::envs;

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
    let mut env = envs::open_default(env_id, episodes.max(1))?;
    let space = env.action_space();
    let k = env.num_envs();
    let mut rng = Rng::seed(seed);
    run_episodes(env.as_mut(), seed, |_| {
        Ok((0..k).flat_map(|_| space.sample(&mut rng)).collect())
    })
}

/// Runs `episodes` episodes of the env named `env_id` (built in or remote, see
/// [`maxent_proto::envs`]) with the deterministic policy: episode i on copy i, reset from seed
/// `seed + i`, all stepped together.
pub fn evaluate(
    sac: &Sac,
    env_id: &str,
    episodes: usize,
    seed: u64,
) -> Result<EvalResult, EvalError> {
    let mut env = envs::open_default(env_id, episodes.max(1))?;
    evaluate_on(sac, env.as_mut(), seed)
}

/// [`evaluate`] on an open env: one episode per copy.
pub fn evaluate_on(sac: &Sac, env: &mut dyn VecEnv, seed: u64) -> Result<EvalResult, EvalError> {
    // The deterministic policy draws nothing; the stream is there for the signature.
    let mut rng = Rng::seed(seed);
    run_episodes(env, seed, |obs| Ok(sac.act(obs, true, &mut rng)?))
}

/// The first episode of every copy, copy i reset from `seed + i`; copies that finished keep
/// stepping (autoreset) until the last one does, their later steps uncounted.
fn run_episodes(
    env: &mut dyn VecEnv,
    seed: u64,
    mut act: impl FnMut(&[f32]) -> Result<Vec<f32>, EvalError>,
) -> Result<EvalResult, EvalError> {
    let k = env.num_envs();
    let seeds: Vec<u64> = (0..k as u64).map(|i| seed.wrapping_add(i)).collect();
    let mut obs = env.reset(&seeds)?;
    let mut returns = vec![0.0f64; k];
    let mut lengths = vec![0usize; k];
    let mut done = vec![false; k];
    while done.iter().any(|d| !d) {
        let s = env.step(&act(&obs)?)?;
        for i in 0..k {
            if done[i] {
                continue;
            }
            returns[i] += s.rewards[i] as f64;
            lengths[i] += 1;
            done[i] = s.done(i);
        }
        obs = s.obs;
    }
    Ok(EvalResult::new(returns, lengths))
}

/// Evaluations of one env, kept open between them (a remote env's host starts once); reopened
/// once when its host went away.
pub struct Evaluator {
    name: String,
    episodes: usize,
    env: Option<Box<dyn VecEnv>>,
}

impl Evaluator {
    pub fn new(name: &str, episodes: usize) -> Self {
        Self {
            name: name.to_string(),
            episodes: episodes.max(1),
            env: None,
        }
    }

    /// The env's (observation, action) spaces, opening it if it is not open.
    pub fn spaces(&mut self) -> Result<(Space, Space), EvalError> {
        if self.env.is_none() {
            self.env = Some(envs::open_default(&self.name, self.episodes)?);
        }
        let env = self.env.as_ref().expect("opened above");
        Ok((env.observation_space(), env.action_space()))
    }

    /// `episodes` deterministic episodes, reset from `seed`, `seed + 1`, ...
    pub fn evaluate(&mut self, sac: &Sac, seed: u64) -> Result<EvalResult, EvalError> {
        for attempt in 0..2 {
            if self.env.is_none() {
                self.env = Some(envs::open_default(&self.name, self.episodes)?);
            }
            let env = self.env.as_mut().expect("opened above");
            match evaluate_on(sac, env.as_mut(), seed) {
                Err(EvalError::Env(e)) if e.is_transient() && attempt == 0 => {
                    tracing::warn!("evaluation env lost ({e}); reopening it");
                    self.env = None;
                }
                r => return r,
            }
        }
        unreachable!("the second attempt returns")
    }
}
