//! K copies of one environment stepped together: the interface every consumer (the actor's
//! collector, evaluation, `train`, `demos record`, `env step`) drives, whether the copies are
//! built in ([`Local`]) or served by an environment host over `maxent.v1.EnvService`
//! (`maxent_proto::envs`).
//!
//! The contract is Gymnasium's vector API with same-step autoreset: a step that ends a copy's
//! episode returns that episode's final observation in `next_obs` and the next episode's first in
//! `obs`, so a caller stores the true `next_obs` and a time-limit end still bootstraps. Resets
//! and steps are fallible: a remote host can go away. After an error that
//! [`EnvError::is_transient`] calls transient, a `reset` may bring the copies back (a remote env
//! reconnects, or restarts the host it supervises); every episode in flight is then lost.

use super::{make, Env, EnvError};
use crate::rng::Rng;
use crate::space::Space;

/// One step of every copy.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct VecStep {
    /// K × obs_dim: next observations; for copies whose episode ended, the next episode's first.
    pub obs: Vec<f32>,
    pub rewards: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    /// K × obs_dim: the true next observation of every copy (the final one of an episode that
    /// ended, else the same row as `obs`).
    pub next_obs: Vec<f32>,
}

impl VecStep {
    /// Whether copy `i`'s episode ended at this step.
    pub fn done(&self, i: usize) -> bool {
        self.terminated[i] || self.truncated[i]
    }
}

/// An RGB image of a copy: `height × width × 3` bytes, row-major.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Frame {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<u8>,
}

/// K copies of one environment, stepped together, with same-step autoreset.
pub trait VecEnv: Send {
    /// The environment's id as the user named it (`Pendulum-v1`, `gym:HalfCheetah-v5`,
    /// `grpc://host:5000/my_pkg:Robot-v0`).
    fn id(&self) -> &str;
    /// K.
    fn num_envs(&self) -> usize;
    fn observation_space(&self) -> Space;
    fn action_space(&self) -> Space;
    /// The time limit in steps, where the environment has one.
    fn max_episode_steps(&self) -> Option<usize>;
    /// Starts a new episode in every copy, copy i drawing from `seeds[i]` (later autoresets of
    /// that copy continue its stream). Returns K × obs_dim observations.
    fn reset(&mut self, seeds: &[u64]) -> Result<Vec<f32>, EnvError>;
    /// Steps copy i with row i of `actions` (K × act_dim; a discrete action is one f32 holding
    /// its index). Copies whose episode ends are reset in the same step.
    fn step(&mut self, actions: &[f32]) -> Result<VecStep, EnvError>;
    /// A frame of copy `index` as it is now, where the env renders (`None`: it does not).
    fn render(&mut self, index: usize) -> Result<Option<Frame>, EnvError> {
        let _ = index;
        Ok(None)
    }
}

/// K built-in environments (see [`make`]), each with its own RNG stream.
pub struct Local {
    id: String,
    envs: Vec<Box<dyn Env>>,
    rngs: Vec<Rng>,
    obs_dim: usize,
    act_dim: usize,
    started: bool,
}

impl Local {
    /// `k` copies of the built-in environment `id`.
    pub fn new(id: &str, k: usize) -> Result<Self, EnvError> {
        if k == 0 {
            return Err(EnvError::NoCopies);
        }
        let envs = (0..k).map(|_| make(id)).collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            id: id.to_string(),
            obs_dim: envs[0].observation_space().flat_dim(),
            act_dim: envs[0].action_space().flat_dim(),
            rngs: (0..k).map(|i| Rng::seed(i as u64)).collect(),
            envs,
            started: false,
        })
    }
}

impl VecEnv for Local {
    fn id(&self) -> &str {
        &self.id
    }

    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    fn observation_space(&self) -> Space {
        self.envs[0].observation_space()
    }

    fn action_space(&self) -> Space {
        self.envs[0].action_space()
    }

    fn max_episode_steps(&self) -> Option<usize> {
        Some(self.envs[0].max_episode_steps())
    }

    fn reset(&mut self, seeds: &[u64]) -> Result<Vec<f32>, EnvError> {
        check_len("seeds", seeds.len(), self.envs.len())?;
        let mut obs = Vec::with_capacity(self.envs.len() * self.obs_dim);
        for ((env, rng), &seed) in self.envs.iter_mut().zip(&mut self.rngs).zip(seeds) {
            *rng = Rng::seed(seed);
            obs.extend(env.reset(rng));
        }
        self.started = true;
        Ok(obs)
    }

    fn step(&mut self, actions: &[f32]) -> Result<VecStep, EnvError> {
        if !self.started {
            return Err(EnvError::NotReset);
        }
        let k = self.envs.len();
        // One copy takes the whole action, so the env checks it itself, with its own message.
        let per = if k == 1 {
            actions.len()
        } else {
            check_len("action values", actions.len(), k * self.act_dim)?;
            self.act_dim
        };
        let mut out = VecStep {
            obs: Vec::with_capacity(k * self.obs_dim),
            rewards: Vec::with_capacity(k),
            terminated: Vec::with_capacity(k),
            truncated: Vec::with_capacity(k),
            next_obs: Vec::with_capacity(k * self.obs_dim),
        };
        for (i, (env, rng)) in self.envs.iter_mut().zip(&mut self.rngs).enumerate() {
            let s = env.step(&actions[i * per..(i + 1) * per])?;
            out.next_obs.extend_from_slice(&s.obs);
            if s.terminated || s.truncated {
                out.obs.extend(env.reset(rng));
            } else {
                out.obs.extend(s.obs);
            }
            out.rewards.push(s.reward);
            out.terminated.push(s.terminated);
            out.truncated.push(s.truncated);
        }
        Ok(out)
    }
}

fn check_len(what: &'static str, got: usize, expected: usize) -> Result<(), EnvError> {
    if got != expected {
        return Err(EnvError::BatchLen {
            what,
            expected,
            got,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The vector of K built-ins steps each copy as the single env does, autoresets a copy whose
    /// episode ended in the same step (its final observation in `next_obs`, the next episode's
    /// first in `obs`) and continues each copy's stream from its reset seed.
    #[test]
    fn local_copies_step_like_single_envs_with_same_step_autoreset() {
        let mut v = Local::new("Pendulum-v1", 2).unwrap();
        assert_eq!(v.step(&[0.0, 0.0]).unwrap_err(), EnvError::NotReset);
        let obs = v.reset(&[5, 9]).unwrap();
        let mut singles: Vec<(Box<dyn Env>, Rng)> = [5u64, 9]
            .iter()
            .map(|&s| (make("Pendulum-v1").unwrap(), Rng::seed(s)))
            .collect();
        let first: Vec<f32> = singles.iter_mut().flat_map(|(e, r)| e.reset(r)).collect();
        assert_eq!(obs, first);
        for t in 0..201 {
            let a = [0.5, -1.0];
            let s = v.step(&a).unwrap();
            for (i, (e, r)) in singles.iter_mut().enumerate() {
                let one = e.step(&a[i..i + 1]).unwrap();
                assert_eq!(&s.next_obs[i * 3..i * 3 + 3], &one.obs[..], "t={t}");
                assert_eq!(s.rewards[i], one.reward);
                assert_eq!(s.truncated[i], t == 199);
                let next = if one.truncated { e.reset(r) } else { one.obs };
                assert_eq!(&s.obs[i * 3..i * 3 + 3], &next[..], "t={t}");
            }
        }
        let err = v.step(&[0.0]).unwrap_err();
        assert!(err.to_string().contains("expected 2"), "{err}");
        assert_eq!(Local::new("Pendulum-v1", 0).err(), Some(EnvError::NoCopies));
    }
}
