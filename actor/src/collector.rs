//! Steps K environments together: one batched policy call for all K observations, then one
//! batched env step, with the resulting transitions appended to a batch tagged with actor id,
//! episode id and the policy version that acted. The copies reset themselves when an episode
//! ends (same-step autoreset, see [`VecEnv`]); finished episodes' returns are recorded.
//!
//! A remote environment can go away mid-episode (its host killed, the network cut). Then the
//! step that failed stores nothing, every episode in flight is abandoned (what was shipped of
//! them is valid transitions; none gets a broken `next_obs`), and the collector resets the
//! copies, which reconnects, for up to `reconnect_for` before it gives up with the error.

use maxent_core::batch::{Batch, BatchSpec};
use maxent_core::env::{EnvError, VecEnv};
use maxent_core::rng::Rng;
use maxent_core::space::Space;
use std::time::{Duration, Instant};

/// How long a collector keeps trying to bring a remote environment back by default.
pub const RECONNECT_FOR: Duration = Duration::from_secs(60);

/// A finished episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeStat {
    pub episode_id: u64,
    pub ret: f64,
    pub len: usize,
    pub terminated: bool,
}

/// K copies of one environment, stepped in lockstep.
pub struct Collector {
    env: Box<dyn VecEnv>,
    /// K × obs_dim: the observation each copy acts on next.
    obs: Vec<f32>,
    episode: Vec<u64>,
    ret: Vec<f64>,
    len: Vec<usize>,
    actor_id: u32,
    next_episode: u64,
    obs_dim: usize,
    act_dim: usize,
    action_space: Space,
    /// Seeds the resets after a reconnect (a stream of its own, so the others stay as they were).
    recovery_seed: u64,
    reconnect_for: Duration,
    pub env_steps: u64,
    /// Times the environment was brought back after a transient failure.
    pub reconnects: u64,
    /// Episodes abandoned because the environment went away.
    pub abandoned: u64,
}

impl Collector {
    /// Drives `env` for actor `actor_id`: copy i is reset from the seed of `rng.fork(i)`.
    pub fn new(mut env: Box<dyn VecEnv>, actor_id: u32, rng: &mut Rng) -> Result<Self, EnvError> {
        let k = env.num_envs();
        let seeds: Vec<u64> = (0..k as u64).map(|i| rng.fork_seed(i)).collect();
        let obs = env.reset(&seeds)?;
        let action_space = env.action_space();
        Ok(Self {
            act_dim: action_space.flat_dim(),
            action_space,
            obs_dim: env.observation_space().flat_dim(),
            obs,
            episode: (0..k as u64).collect(),
            ret: vec![0.0; k],
            len: vec![0; k],
            actor_id,
            next_episode: k as u64,
            recovery_seed: seeds[0] ^ 0x5eed_0f4e_c0de,
            reconnect_for: RECONNECT_FOR,
            env_steps: 0,
            reconnects: 0,
            abandoned: 0,
            env,
        })
    }

    /// Numbers this actor's episodes from `first` on (a restarted actor's start past its
    /// predecessors', so (actor id, episode id) stays unique across restarts).
    pub fn first_episode(mut self, first: u64) -> Self {
        let k = self.episode.len() as u64;
        self.episode = (first..first + k).collect();
        self.next_episode = first + k;
        self
    }

    /// How long to keep trying to bring a remote environment back before failing.
    pub fn reconnect_for(mut self, d: Duration) -> Self {
        self.reconnect_for = d;
        self
    }

    pub fn num_envs(&self) -> usize {
        self.episode.len()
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
        self.env.observation_space()
    }

    /// The environment's id as named.
    pub fn env_id(&self) -> &str {
        self.env.id()
    }

    /// A uniformly random action for each env (`K × act_dim`), as used before learning starts.
    pub fn random_actions(&self, rng: &mut Rng) -> Vec<f32> {
        (0..self.num_envs())
            .flat_map(|_| random_action(&self.action_space, rng))
            .collect()
    }

    /// One step of every env. `policy` gets the `K × obs_dim` observations and returns
    /// `K × act_dim` actions; transitions go to `out`, finished episodes to `finished`. A step
    /// that fails transiently stores nothing and starts new episodes in every copy (see the
    /// module doc); the returned count is the transitions stored (K, or 0 after a reconnect).
    pub fn step<E: From<EnvError>>(
        &mut self,
        policy: impl FnOnce(&[f32]) -> Result<Vec<f32>, E>,
        policy_version: u64,
        out: &mut Batch,
        finished: &mut Vec<EpisodeStat>,
    ) -> Result<usize, E> {
        let k = self.num_envs();
        let actions = policy(&self.obs)?;
        assert_eq!(
            actions.len(),
            k * self.act_dim,
            "policy returned wrong size"
        );
        let s = match self.env.step(&actions) {
            Ok(s) => s,
            Err(e) if e.is_transient() => {
                self.recover(e)?;
                return Ok(0);
            }
            Err(e) => return Err(e.into()),
        };
        let (d, a) = (self.obs_dim, self.act_dim);
        for i in 0..k {
            out.obs.extend_from_slice(&self.obs[i * d..(i + 1) * d]);
            out.action.extend_from_slice(&actions[i * a..(i + 1) * a]);
            out.reward.push(s.rewards[i]);
            out.next_obs
                .extend_from_slice(&s.next_obs[i * d..(i + 1) * d]);
            out.terminated.push(s.terminated[i]);
            out.truncated.push(s.truncated[i]);
            out.actor_id.push(self.actor_id);
            out.episode_id.push(self.episode[i]);
            out.policy_version.push(policy_version);
            self.ret[i] += s.rewards[i] as f64;
            self.len[i] += 1;
            if s.done(i) {
                finished.push(EpisodeStat {
                    episode_id: self.episode[i],
                    ret: self.ret[i],
                    len: self.len[i],
                    terminated: s.terminated[i],
                });
                self.new_episode(i);
            }
        }
        self.obs = s.obs;
        self.env_steps += k as u64;
        Ok(k)
    }

    fn new_episode(&mut self, i: usize) {
        self.episode[i] = self.next_episode;
        self.next_episode += 1;
        self.ret[i] = 0.0;
        self.len[i] = 0;
    }

    /// Brings the environment back after `first` (transient), resetting every copy; gives up
    /// after `reconnect_for`.
    fn recover(&mut self, first: EnvError) -> Result<(), EnvError> {
        let t0 = Instant::now();
        tracing::warn!(
            env = self.env.id(),
            "environment lost, reconnecting: {first}"
        );
        let mut last = first;
        let mut wait = Duration::from_millis(200);
        loop {
            if t0.elapsed() >= self.reconnect_for {
                return Err(EnvError::Remote {
                    message: format!(
                        "{}: gave up reconnecting after {:.0} s: {last}",
                        self.env.id(),
                        self.reconnect_for.as_secs_f64()
                    ),
                    transient: false,
                });
            }
            let mut rng = Rng::seed(self.recovery_seed).fork(self.reconnects);
            let seeds: Vec<u64> = (0..self.num_envs() as u64)
                .map(|i| rng.fork_seed(i))
                .collect();
            match self.env.reset(&seeds) {
                Ok(obs) => {
                    self.obs = obs;
                    self.reconnects += 1;
                    self.abandoned += self.num_envs() as u64;
                    for i in 0..self.num_envs() {
                        self.new_episode(i);
                    }
                    tracing::info!(
                        env = self.env.id(),
                        after_s = t0.elapsed().as_secs_f64(),
                        "environment back; new episodes in every copy"
                    );
                    return Ok(());
                }
                Err(e) if e.is_transient() => {
                    last = e;
                    std::thread::sleep(wait.min(self.reconnect_for.saturating_sub(t0.elapsed())));
                    wait = (wait * 2).min(Duration::from_secs(5));
                }
                Err(e) => return Err(e),
            }
        }
    }
}

/// A uniformly random element of `space` (a box needs finite bounds).
pub fn random_action(space: &Space, rng: &mut Rng) -> Vec<f32> {
    space.sample(rng)
}

#[cfg(test)]
mod tests {
    use super::*;
    use maxent_core::env::{Local, VecStep};

    #[test]
    fn steps_all_envs_and_resets_finished_ones() {
        let mut rng = Rng::seed(0);
        let env = Box::new(Local::new("Pendulum-v1", 3).unwrap());
        let mut c = Collector::new(env, 7, &mut rng).unwrap();
        let mut out = Batch::with_capacity(c.spec(), 3 * 200);
        let mut done = Vec::new();
        for _ in 0..200 {
            c.step::<EnvError>(|o| Ok(vec![0.0; o.len() / 3]), 5, &mut out, &mut done)
                .unwrap();
        }
        assert_eq!(out.len(), 600);
        out.validate().unwrap();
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

    /// An environment that fails transiently every `fail_every` steps, and whose first
    /// `failed_resets` resets after a failure fail too (a host being restarted).
    struct Flaky {
        inner: Local,
        steps: usize,
        fail_every: usize,
        failed_resets: usize,
        resets_left_to_fail: usize,
        broken: bool,
    }

    impl VecEnv for Flaky {
        fn id(&self) -> &str {
            "flaky"
        }
        fn num_envs(&self) -> usize {
            self.inner.num_envs()
        }
        fn observation_space(&self) -> Space {
            self.inner.observation_space()
        }
        fn action_space(&self) -> Space {
            self.inner.action_space()
        }
        fn max_episode_steps(&self) -> Option<usize> {
            self.inner.max_episode_steps()
        }
        fn reset(&mut self, seeds: &[u64]) -> Result<Vec<f32>, EnvError> {
            if self.resets_left_to_fail > 0 {
                self.resets_left_to_fail -= 1;
                return Err(EnvError::Remote {
                    message: "host restarting".into(),
                    transient: true,
                });
            }
            self.broken = false;
            self.inner.reset(seeds)
        }
        fn step(&mut self, actions: &[f32]) -> Result<VecStep, EnvError> {
            assert!(!self.broken, "stepped a broken session without a reset");
            self.steps += 1;
            if self.steps.is_multiple_of(self.fail_every) {
                self.broken = true;
                self.resets_left_to_fail = self.failed_resets;
                return Err(EnvError::Remote {
                    message: "connection reset".into(),
                    transient: true,
                });
            }
            self.inner.step(actions)
        }
    }

    /// A transient failure stores nothing of the failed step, abandons the episodes in flight and
    /// starts new ones once a reset succeeds; no stored transition straddles the break (every
    /// episode's transitions chain, obs of t+1 = next_obs of t). A failure that outlasts the
    /// reconnect window is an error naming the cause.
    #[test]
    fn a_lost_environment_is_reset_and_nothing_straddles_the_break() {
        let flaky = Flaky {
            inner: Local::new("Pendulum-v1", 2).unwrap(),
            steps: 0,
            fail_every: 7,
            failed_resets: 2,
            resets_left_to_fail: 0,
            broken: false,
        };
        let mut rng = Rng::seed(1);
        let mut c = Collector::new(Box::new(flaky), 0, &mut rng)
            .unwrap()
            .reconnect_for(Duration::from_secs(10));
        let mut out = Batch::with_capacity(c.spec(), 100);
        let mut done = Vec::new();
        let mut stored = 0;
        for t in 0..30usize {
            stored += c
                .step::<EnvError>(
                    |o| Ok(vec![(t % 3) as f32 - 1.0; o.len() / 3]),
                    1,
                    &mut out,
                    &mut done,
                )
                .unwrap();
        }
        assert_eq!(c.reconnects, 4, "steps 7, 14, 21, 28 failed");
        assert_eq!(c.abandoned, 8);
        assert_eq!(stored, (30 - 4) * 2);
        assert_eq!(out.len(), stored);
        assert_eq!(c.env_steps as usize, stored);
        // Group by episode; each episode's rows chain, and there are 5 episodes per copy.
        let mut by_ep: std::collections::BTreeMap<u64, Vec<usize>> = Default::default();
        for i in 0..out.len() {
            by_ep.entry(out.episode_id[i]).or_default().push(i);
        }
        assert_eq!(by_ep.len(), 10);
        for rows in by_ep.values() {
            for w in rows.windows(2) {
                assert_eq!(
                    out.next_obs[w[0] * 3..w[0] * 3 + 3],
                    out.obs[w[1] * 3..w[1] * 3 + 3]
                );
            }
        }
        // A host that stays away: the error says what happened.
        let never = Flaky {
            inner: Local::new("Pendulum-v1", 1).unwrap(),
            steps: 0,
            fail_every: 1,
            failed_resets: usize::MAX,
            resets_left_to_fail: 0,
            broken: false,
        };
        let mut c = Collector::new(Box::new(never), 0, &mut rng)
            .unwrap()
            .reconnect_for(Duration::from_millis(300));
        let err = c
            .step::<EnvError>(|_| Ok(vec![0.0]), 1, &mut out, &mut done)
            .unwrap_err();
        assert!(!err.is_transient());
        assert!(err.to_string().contains("gave up reconnecting"), "{err}");
        assert!(err.to_string().contains("host restarting"), "{err}");
    }
}
