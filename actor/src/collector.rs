//! Steps K environments together: one batched policy call for all K observations, then one env
//! step each, with the resulting transitions appended to a batch tagged with actor id, episode id
//! and the policy version that acted. Finished episodes are reset and their returns recorded.

use maxent_core::batch::{Batch, BatchSpec, Transition};
use maxent_core::env::{self, Env, EnvError};
use maxent_core::rng::Rng;
use maxent_core::space::Space;

/// A finished episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeStat {
    pub episode_id: u64,
    pub ret: f64,
    pub len: usize,
    pub terminated: bool,
}

/// K environments of one id, stepped in lockstep.
pub struct Collector {
    envs: Vec<Box<dyn Env>>,
    rngs: Vec<Rng>,
    obs: Vec<Vec<f32>>,
    episode: Vec<u64>,
    ret: Vec<f64>,
    len: Vec<usize>,
    actor_id: u32,
    next_episode: u64,
    obs_dim: usize,
    act_dim: usize,
    action_space: Space,
    /// Scratch: the K observations as one `K × obs_dim` array.
    obs_flat: Vec<f32>,
    pub env_steps: u64,
}

impl Collector {
    /// `k` environments `env_id` for actor `actor_id`, each with its own RNG stream from `rng`.
    pub fn new(env_id: &str, k: usize, actor_id: u32, rng: &mut Rng) -> Result<Self, EnvError> {
        assert!(k > 0, "a collector needs at least one environment");
        let mut envs = Vec::with_capacity(k);
        let mut rngs = Vec::with_capacity(k);
        let mut obs = Vec::with_capacity(k);
        for i in 0..k {
            let mut e = env::make(env_id)?;
            let mut r = rng.fork(i as u64);
            obs.push(e.reset(&mut r));
            envs.push(e);
            rngs.push(r);
        }
        let obs_dim = envs[0].observation_space().flat_dim();
        let action_space = envs[0].action_space();
        Ok(Self {
            act_dim: action_space.flat_dim(),
            action_space,
            obs_dim,
            envs,
            rngs,
            obs,
            episode: (0..k as u64).collect(),
            ret: vec![0.0; k],
            len: vec![0; k],
            actor_id,
            next_episode: k as u64,
            obs_flat: Vec::with_capacity(k * obs_dim),
            env_steps: 0,
        })
    }

    pub fn num_envs(&self) -> usize {
        self.envs.len()
    }

    pub fn spec(&self) -> BatchSpec {
        BatchSpec {
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
        }
    }

    pub fn action_space(&self) -> &Space {
        &self.action_space
    }

    pub fn observation_space(&self) -> Space {
        self.envs[0].observation_space()
    }

    /// A uniformly random action for each env (`K × act_dim`), as used before learning starts.
    pub fn random_actions(&self, rng: &mut Rng) -> Vec<f32> {
        (0..self.envs.len())
            .flat_map(|_| random_action(&self.action_space, rng))
            .collect()
    }

    /// One step of every env. `policy` gets the `K × obs_dim` observations and returns
    /// `K × act_dim` actions; transitions go to `out`, finished episodes to `finished`.
    pub fn step<E: From<EnvError>>(
        &mut self,
        policy: impl FnOnce(&[f32]) -> Result<Vec<f32>, E>,
        policy_version: u64,
        out: &mut Batch,
        finished: &mut Vec<EpisodeStat>,
    ) -> Result<(), E> {
        self.obs_flat.clear();
        for o in &self.obs {
            self.obs_flat.extend_from_slice(o);
        }
        let actions = policy(&self.obs_flat)?;
        assert_eq!(
            actions.len(),
            self.envs.len() * self.act_dim,
            "policy returned wrong size"
        );
        for (i, env) in self.envs.iter_mut().enumerate() {
            let a = &actions[i * self.act_dim..(i + 1) * self.act_dim];
            let s = env.step(a)?;
            self.ret[i] += s.reward as f64;
            self.len[i] += 1;
            let next = s.obs;
            out.push(&Transition {
                obs: std::mem::take(&mut self.obs[i]),
                action: a.to_vec(),
                reward: s.reward,
                next_obs: next.clone(),
                terminated: s.terminated,
                truncated: s.truncated,
                actor_id: self.actor_id,
                episode_id: self.episode[i],
                policy_version,
            });
            if s.terminated || s.truncated {
                finished.push(EpisodeStat {
                    episode_id: self.episode[i],
                    ret: self.ret[i],
                    len: self.len[i],
                    terminated: s.terminated,
                });
                self.obs[i] = env.reset(&mut self.rngs[i]);
                self.episode[i] = self.next_episode;
                self.next_episode += 1;
                self.ret[i] = 0.0;
                self.len[i] = 0;
            } else {
                self.obs[i] = next;
            }
        }
        self.env_steps += self.envs.len() as u64;
        Ok(())
    }
}

/// A uniformly random element of `space` (a box needs finite bounds).
pub fn random_action(space: &Space, rng: &mut Rng) -> Vec<f32> {
    space.sample(rng)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_all_envs_and_resets_finished_ones() {
        let mut rng = Rng::seed(0);
        let mut c = Collector::new("Pendulum-v1", 3, 7, &mut rng).unwrap();
        let mut out = Batch::with_capacity(c.spec(), 3 * 200);
        let mut done = Vec::new();
        for _ in 0..200 {
            c.step::<EnvError>(|o| Ok(vec![0.0; o.len() / 3]), 5, &mut out, &mut done)
                .unwrap();
        }
        assert_eq!(out.len(), 600);
        assert_eq!(done.len(), 3, "three episodes truncated at 200 steps");
        assert!(done.iter().all(|e| e.len == 200 && !e.terminated));
        assert!(out.actor_id.iter().all(|&a| a == 7));
        assert!(out.policy_version.iter().all(|&v| v == 5));
        assert_eq!(out.truncated.iter().filter(|&&t| t).count(), 3);
        // Consecutive transitions of one env chain: next_obs of step t is obs of step t+1.
        assert_eq!(&out.next_obs[0..3], &out.obs[9..12]);
        // After the reset, a new episode id.
        let mut more = Batch::with_capacity(c.spec(), 3);
        c.step::<EnvError>(|o| Ok(vec![0.0; o.len() / 3]), 5, &mut more, &mut done)
            .unwrap();
        assert!(more.episode_id.iter().all(|&e| e >= 3));
    }
}
