//! Per-actor exploration: how an actor turns its copy of the policy into the actions it takes.
//!
//! Every exploration setting is an [`Arm`] — a pair (ε, scale): with probability ε an env gets a
//! uniformly random action from the action space (for a box that is a uniform point of the box,
//! for discrete actions a uniform index), otherwise the policy's action sampled with its noise
//! scaled by `scale` ([`Sac::act_scaled`]: the Gaussian σ × scale for a box, the softmax
//! temperature for discrete actions; 1 is SAC's own sampling, 0 the deterministic action).
//!
//! An [`ExplorationSpec`] (the `--explore` flag of `maxent actor`: `policy`, `eps:…`, `apex:…`
//! or `bandit:…`) chooses how the arm is set; `pink` and `colored:…` instead replace the
//! policy's white Gaussian draws by temporally correlated ones (`maxent_core::explore::colored`),
//! one sequence per env and action dimension, restarted at each of the env's episodes. The spec, its grammar and [`Arm`] are plain
//! values with no I/O, so they live in `maxent_core::explore` (`exploration_spec`, where the
//! grammar is documented, and `arm`) and are re-exported here; this module runs them.
//!
//! Only the bandit draws from its own stream (forked off the actor's [`Rng`] when the
//! [`Exploration`] is made); every other draw comes from the `rng` passed to
//! [`Exploration::actions`], so the default `policy` mode consumes exactly what the actor's plain
//! `policy.act(obs, false, rng)` did.

use std::collections::VecDeque;

use maxent_core::explore::arm::check_scale;
use maxent_core::explore::{apex_epsilon, ColoredNoise, EpsilonSchedule, Strategy};
use maxent_core::rng::Rng;
use maxent_core::sac::{Sac, SacError};
use maxent_core::space::Space;
use serde_json::{json, Value};

pub use maxent_core::explore::exploration_spec::{
    BanditReward, BanditSpec, ExplorationSpec, ExplorationSpecError, DEFAULT_ARMS, DEFAULT_EPSILON,
    DEFAULT_EPSILON_END, DEFAULT_EPSILON_START, DEFAULT_RANK_WINDOW,
};
pub use maxent_core::explore::Arm;

use crate::collector::{random_action, EpisodeStat};

/// Why exploration could not be set up or could not act.
#[derive(Debug, thiserror::Error)]
pub enum ExplorationError {
    /// Settings that do not fit together (e.g. an Ape-X actor id ≥ the number of actors).
    #[error("exploration: {0}")]
    Config(String),
    /// The policy failed to act.
    #[error(transparent)]
    Policy(#[from] SacError),
}

/// A policy an actor can act with: actions (`n × act_dim`, in the env's action space) for `n`
/// observations, the exploration noise scaled by `scale` (1: the policy's own sampling, 0:
/// deterministic). Implemented by [`Sac`] through [`Sac::act_scaled`]; tests use stand-ins.
pub trait ScaledPolicy {
    /// See the trait documentation.
    fn act_scaled(&self, obs: &[f32], scale: f64, rng: &mut Rng) -> Result<Vec<f32>, SacError>;

    /// Actions from given standard-normal draws `eps` (`n × act_dim`) in place of the
    /// policy's own white noise ([`Sac::act_with_noise`]), for colored exploration. A policy
    /// without a Gaussian to put them in refuses.
    fn act_with_noise(&self, obs: &[f32], eps: &[f32]) -> Result<Vec<f32>, SacError> {
        let _ = (obs, eps);
        Err(SacError::Config(
            "this policy cannot act with given noise".into(),
        ))
    }
}

impl ScaledPolicy for Sac {
    fn act_scaled(&self, obs: &[f32], scale: f64, rng: &mut Rng) -> Result<Vec<f32>, SacError> {
        Sac::act_scaled(self, obs, scale, rng)
    }

    fn act_with_noise(&self, obs: &[f32], eps: &[f32]) -> Result<Vec<f32>, SacError> {
        Sac::act_with_noise(self, obs, eps)
    }
}

/// Checks that `spec` can act in `space` before anything runs: colored noise needs a box.
pub fn check_space(spec: &ExplorationSpec, space: &Space) -> Result<(), ExplorationError> {
    match (spec, space) {
        (ExplorationSpec::Colored { .. }, Space::Discrete { n }) => {
            Err(ExplorationError::Config(format!(
                "{spec} needs a box action space; this env has {n} discrete actions (use \
                 policy, eps, apex or bandit)"
            )))
        }
        _ => Ok(()),
    }
}

/// The bandit meta-controller's state (Agent57-style: one arm per episode, paid with the
/// episode's return).
///
/// **Reward.** [`Strategy::update`] takes one reward per pull, and the strategies' scales are
/// fixed: SW-UCB's bonus β·sqrt(1/N) and Gaussian Thompson's noise σ = 1 assume rewards of
/// order 1, Beta Thompson needs rewards in [0, 1]. Raw returns (Pendulum: about −1500 to 0)
/// would make the bonus vanish and the posteriors collapse, and min–max normalisation shifts
/// under the rewards already recorded. So by default ([`BanditReward::Rank`]) an episode pays
/// its return's rank among this actor's last `window` returns (of any arm) — in [0, 1], free of
/// the env's reward scale and robust to outliers, and tracking an improving policy the way
/// SW-UCB's window tracks a non-stationary bandit. `reward=raw` passes the return through, for
/// returns already of order 1.
///
/// **Several envs.** Each env runs its own episode with its own arm, so several pulls can be
/// outstanding at once; the first `n_arms` selections go round-robin over the arms (so each is
/// tried even while the first episodes run), after that the strategy chooses. An episode that
/// had uniformly random warm-up steps (before the first weights) does not say anything about
/// its arm and is not reported to the strategy.
struct Meta {
    arms: Vec<Arm>,
    strategy: Box<dyn Strategy>,
    label: String,
    reward: BanditReward,
    rng: Rng,
    /// The arm of each env's running episode.
    current: Vec<usize>,
    /// Whether each env's running episode had warm-up steps.
    warm: Vec<bool>,
    /// Episodes started per arm.
    pulls: Vec<u64>,
    /// Finished episodes reported to the strategy, per arm, and the sum of their returns.
    finished: Vec<u64>,
    return_sums: Vec<f64>,
    selections: u64,
    skipped: u64,
    recent: VecDeque<f64>,
}

impl Meta {
    fn new(spec: &BanditSpec, num_envs: usize, rng: &mut Rng) -> Result<Self, ExplorationError> {
        if spec.arms.is_empty() {
            return Err(ExplorationError::Config("a bandit needs arms".into()));
        }
        if let Some(e) = spec
            .arms
            .iter()
            .find_map(|a| a.validate().err())
            .or_else(|| spec.strategy.validate().err().map(|e| e.to_string()))
        {
            return Err(ExplorationError::Config(e));
        }
        let n = spec.arms.len();
        let mut meta = Self {
            arms: spec.arms.clone(),
            strategy: spec.strategy.build(n),
            label: spec.strategy.label(),
            reward: spec.reward,
            rng: rng.fork(0x6d65_7461),
            current: Vec::with_capacity(num_envs),
            warm: vec![false; num_envs],
            pulls: vec![0; n],
            finished: vec![0; n],
            return_sums: vec![0.0; n],
            selections: 0,
            skipped: 0,
            recent: VecDeque::new(),
        };
        for _ in 0..num_envs {
            let arm = meta.select();
            meta.current.push(arm);
        }
        Ok(meta)
    }

    fn select(&mut self) -> usize {
        let n = self.arms.len();
        let arm = if self.selections < n as u64 {
            self.selections as usize
        } else {
            self.strategy.select(&mut self.rng).min(n - 1)
        };
        self.selections += 1;
        self.pulls[arm] += 1;
        arm
    }

    /// The bandit reward for `ret` (see the type's documentation); records `ret`.
    fn reward(&mut self, ret: f64) -> f64 {
        match self.reward {
            BanditReward::Raw => ret,
            BanditReward::Rank { window } => {
                let r = if self.recent.is_empty() {
                    0.5
                } else {
                    let (mut below, mut equal) = (0usize, 0usize);
                    for &h in &self.recent {
                        if h < ret {
                            below += 1;
                        } else if h == ret {
                            equal += 1;
                        }
                    }
                    (below as f64 + 0.5 * equal as f64) / self.recent.len() as f64
                };
                self.recent.push_back(ret);
                while self.recent.len() > window {
                    self.recent.pop_front();
                }
                r
            }
        }
    }

    fn episode_end(&mut self, env: usize, ret: f64) {
        let arm = self.current[env];
        if self.warm[env] || !ret.is_finite() {
            self.skipped += 1;
        } else {
            let r = self.reward(ret);
            self.strategy.update(arm, r);
            self.finished[arm] += 1;
            self.return_sums[arm] += ret;
        }
        self.warm[env] = false;
        self.current[env] = self.select();
    }
}

enum Mode {
    Policy,
    /// ε-greedy or Ape-X: one schedule for all envs (Ape-X's is constant).
    Fixed {
        schedule: EpsilonSchedule,
        scale: f64,
    },
    Bandit(Box<Meta>),
    /// Colored noise in the policy's sample; the generator is made at the first policy action,
    /// when the action dimension is known.
    Colored {
        beta: f64,
        scale: f64,
        len: usize,
        rng: Rng,
        noise: Option<ColoredNoise>,
    },
}

/// One actor's exploration state for its `num_envs` envs stepped together; see the module
/// documentation.
pub struct Exploration {
    spec: ExplorationSpec,
    mode: Mode,
    num_envs: usize,
    actor_id: usize,
    num_actors: usize,
    env_steps: u64,
}

impl Exploration {
    /// Exploration for actor `actor_id` of `num_actors` (used by Ape-X only) stepping
    /// `num_envs` envs. The bandit forks its own stream off `rng` here (the other modes leave
    /// `rng` untouched) and picks each env's first arm; colored noise forks its stream too.
    pub fn new(
        spec: &ExplorationSpec,
        actor_id: usize,
        num_actors: usize,
        num_envs: usize,
        rng: &mut Rng,
    ) -> Result<Self, ExplorationError> {
        if num_envs == 0 {
            return Err(ExplorationError::Config(
                "an actor needs at least one env".into(),
            ));
        }
        if num_actors == 0 {
            return Err(ExplorationError::Config(
                "the number of actors must be at least 1".into(),
            ));
        }
        let mode = match spec {
            ExplorationSpec::Policy => Mode::Policy,
            ExplorationSpec::Epsilon { schedule, scale } => {
                schedule
                    .validate()
                    .map_err(|e| ExplorationError::Config(e.0))?;
                check_scale(*scale).map_err(ExplorationError::Config)?;
                Mode::Fixed {
                    schedule: schedule.clone(),
                    scale: *scale,
                }
            }
            ExplorationSpec::Apex {
                epsilon,
                alpha,
                scale,
            } => {
                if actor_id >= num_actors {
                    return Err(ExplorationError::Config(format!(
                        "Ape-X exploration needs the actor id below the number of actors \
                         (actor {actor_id} of {num_actors}; set --num-actors)"
                    )));
                }
                let schedule =
                    EpsilonSchedule::constant(apex_epsilon(actor_id, num_actors, *epsilon, *alpha));
                schedule
                    .validate()
                    .map_err(|e| ExplorationError::Config(e.0))?;
                check_scale(*scale).map_err(ExplorationError::Config)?;
                Mode::Fixed {
                    schedule,
                    scale: *scale,
                }
            }
            ExplorationSpec::Bandit(b) => Mode::Bandit(Box::new(Meta::new(b, num_envs, rng)?)),
            ExplorationSpec::Colored { beta, scale, len } => {
                maxent_core::explore::colored::check(*beta, *len)
                    .map_err(|e| ExplorationError::Config(e.0))?;
                check_scale(*scale).map_err(ExplorationError::Config)?;
                Mode::Colored {
                    beta: *beta,
                    scale: *scale,
                    len: *len,
                    rng: rng.fork(0x636f_6c6f),
                    noise: None,
                }
            }
        };
        Ok(Self {
            spec: spec.clone(),
            mode,
            num_envs,
            actor_id,
            num_actors,
            env_steps: 0,
        })
    }

    /// The spec this was built from.
    pub fn spec(&self) -> &ExplorationSpec {
        &self.spec
    }

    /// The number of envs.
    pub fn num_envs(&self) -> usize {
        self.num_envs
    }

    /// Env steps acted so far (all envs, warm-up steps included): the t of a decaying ε.
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    /// The setting env `env` acts with on its next step.
    pub fn arm(&self, env: usize) -> Arm {
        assert!(env < self.num_envs, "env {env} of {}", self.num_envs);
        match &self.mode {
            Mode::Policy => Arm::POLICY,
            Mode::Colored { scale, .. } => Arm {
                epsilon: 0.0,
                scale: *scale,
            },
            Mode::Fixed { schedule, scale } => Arm {
                epsilon: schedule.value(self.env_steps),
                scale: *scale,
            },
            Mode::Bandit(m) => m.arms[m.current[env]],
        }
    }

    /// The bandit's arm index for env `env`'s running episode (`None` without a bandit).
    pub fn arm_index(&self, env: usize) -> Option<usize> {
        match &self.mode {
            Mode::Bandit(m) => m.current.get(env).copied(),
            _ => None,
        }
    }

    /// The bandit's arms (`None` without a bandit).
    pub fn arms(&self) -> Option<&[Arm]> {
        match &self.mode {
            Mode::Bandit(m) => Some(&m.arms),
            _ => None,
        }
    }

    /// Episodes started per bandit arm, the running ones included (`None` without a bandit).
    pub fn pulls(&self) -> Option<&[u64]> {
        match &self.mode {
            Mode::Bandit(m) => Some(&m.pulls),
            _ => None,
        }
    }

    /// Actions (`num_envs × act_dim`) for the `num_envs × obs_dim` observations `obs`: per env,
    /// with probability ε a uniformly random element of `space`, else `policy`'s action at the
    /// env's noise scale (one batched policy call per distinct scale, over the envs that do
    /// not act randomly). All draws come from `rng`; with ε = 0 and scale s this is exactly
    /// `policy.act_scaled(obs, s, rng)`.
    pub fn actions<P: ScaledPolicy + ?Sized>(
        &mut self,
        obs: &[f32],
        policy: &P,
        space: &Space,
        rng: &mut Rng,
    ) -> Result<Vec<f32>, ExplorationError> {
        let k = self.num_envs;
        if obs.is_empty() || !obs.len().is_multiple_of(k) {
            return Err(ExplorationError::Config(format!(
                "{} observation values for {k} envs",
                obs.len()
            )));
        }
        let obs_dim = obs.len() / k;
        let act_dim = space.flat_dim();
        if let Mode::Colored {
            beta,
            scale,
            len,
            rng: noise_rng,
            noise,
        } = &mut self.mode
        {
            check_space(&self.spec, space)?;
            if noise.is_none() {
                *noise = Some(
                    ColoredNoise::new(*beta, *len, k, act_dim, noise_rng.clone())
                        .map_err(|e| ExplorationError::Config(e.0))?,
                );
            }
            let n = noise.as_mut().expect("made above");
            let eps: Vec<f32> = n
                .sample()
                .into_iter()
                .map(|e| (e as f64 * *scale) as f32)
                .collect();
            self.env_steps += k as u64;
            let acts = policy.act_with_noise(obs, &eps)?;
            if acts.len() != k * act_dim {
                return Err(ExplorationError::Config(format!(
                    "the policy returned {} action values for {k} envs of action dim {act_dim}",
                    acts.len()
                )));
            }
            return Ok(acts);
        }
        let arms: Vec<Arm> = (0..k).map(|i| self.arm(i)).collect();
        self.env_steps += k as u64;
        let mut out = vec![0.0f32; k * act_dim];
        // Which envs act with the policy, grouped by noise scale (in order of first env).
        let mut groups: Vec<(f64, Vec<usize>)> = Vec::new();
        for (i, arm) in arms.iter().enumerate() {
            if arm.epsilon > 0.0 && rng.uniform() < arm.epsilon {
                out[i * act_dim..(i + 1) * act_dim].copy_from_slice(&random_action(space, rng));
            } else {
                match groups.iter_mut().find(|(s, _)| *s == arm.scale) {
                    Some((_, envs)) => envs.push(i),
                    None => groups.push((arm.scale, vec![i])),
                }
            }
        }
        for (scale, envs) in groups {
            let acts = if envs.len() == k {
                policy.act_scaled(obs, scale, rng)?
            } else {
                let sub: Vec<f32> = envs
                    .iter()
                    .flat_map(|&i| obs[i * obs_dim..(i + 1) * obs_dim].iter().copied())
                    .collect();
                policy.act_scaled(&sub, scale, rng)?
            };
            if acts.len() != envs.len() * act_dim {
                return Err(ExplorationError::Config(format!(
                    "the policy returned {} action values for {} envs of action dim {act_dim}",
                    acts.len(),
                    envs.len()
                )));
            }
            for (j, &i) in envs.iter().enumerate() {
                out[i * act_dim..(i + 1) * act_dim]
                    .copy_from_slice(&acts[j * act_dim..(j + 1) * act_dim]);
            }
        }
        Ok(out)
    }

    /// Uniformly random actions for every env, for the steps before the first policy weights
    /// arrive (the same draws as one [`random_action`] per env). They count as env steps, and
    /// the episodes they are part of are not reported to a bandit.
    pub fn warmup_actions(&mut self, space: &Space, rng: &mut Rng) -> Vec<f32> {
        self.env_steps += self.num_envs as u64;
        if let Mode::Bandit(m) = &mut self.mode {
            m.warm.iter_mut().for_each(|w| *w = true);
        }
        (0..self.num_envs)
            .flat_map(|_| random_action(space, rng))
            .collect()
    }

    /// Env `env_index`'s episode ended with return `episode_return`. The bandit pays the
    /// episode's arm (see the reward note on the meta-controller) and picks the arm of the
    /// env's next episode; the other modes ignore it. Panics if `env_index` is out of range.
    pub fn episode_end(&mut self, env_index: usize, episode_return: f64) {
        assert!(
            env_index < self.num_envs,
            "env {env_index} of {}",
            self.num_envs
        );
        match &mut self.mode {
            Mode::Bandit(m) => m.episode_end(env_index, episode_return),
            Mode::Colored { noise: Some(n), .. } => n.reset(env_index),
            _ => {}
        }
    }

    /// [`Exploration::episode_end`] for each of `finished`, its env found by episode id in
    /// `step_episode_ids` (the episode id of each env's transition of the step that finished
    /// them, in env order, i.e. the last `num_envs` entries of the batch's `episode_id`).
    pub fn episodes_finished(&mut self, step_episode_ids: &[u64], finished: &[EpisodeStat]) {
        for e in finished {
            if let Some(i) = step_episode_ids
                .iter()
                .take(self.num_envs)
                .position(|&id| id == e.episode_id)
            {
                self.episode_end(i, e.ret);
            }
        }
    }

    /// The current state as JSON, for the actor's log and summary line: the mode and spec; the
    /// current ε (ε-greedy, Ape-X); per arm the pulls, episodes reported, mean return and the
    /// strategy's estimate, and each env's current arm (bandit).
    pub fn describe(&self) -> Value {
        let spec = self.spec.to_string();
        match &self.mode {
            Mode::Policy => json!({"mode": "policy", "spec": spec}),
            Mode::Colored {
                beta, scale, len, ..
            } => json!({
                "mode": "colored", "spec": spec, "beta": beta, "scale": scale, "len": len,
                "env_steps": self.env_steps,
            }),
            Mode::Fixed { scale, .. } => {
                let mut v = json!({
                    "mode": self.spec.kind(), "spec": spec,
                    "epsilon": self.arm(0).epsilon, "scale": scale, "env_steps": self.env_steps,
                });
                if let ExplorationSpec::Apex { .. } = self.spec {
                    v["actor_id"] = json!(self.actor_id);
                    v["num_actors"] = json!(self.num_actors);
                }
                v
            }
            Mode::Bandit(m) => {
                let estimates = m.strategy.estimates();
                let arms: Vec<Value> = m
                    .arms
                    .iter()
                    .enumerate()
                    .map(|(i, a)| {
                        let mean = if m.finished[i] > 0 {
                            Some(m.return_sums[i] / m.finished[i] as f64)
                        } else {
                            None
                        };
                        json!({
                            "arm": a.to_string(), "pulls": m.pulls[i], "episodes": m.finished[i],
                            "mean_return": mean,
                            "estimate": estimates.get(i).copied().filter(|e| e.is_finite()),
                        })
                    })
                    .collect();
                let current: Vec<String> =
                    m.current.iter().map(|&i| m.arms[i].to_string()).collect();
                json!({
                    "mode": "bandit", "spec": spec, "strategy": m.label,
                    "episodes": m.finished.iter().sum::<u64>(), "skipped": m.skipped,
                    "arms": arms, "current": current,
                })
            }
        }
    }

    /// A one-line summary for the periodic log, e.g. `eps ε=0.53`, `apex ε=0.0164 (actor 3/8)`
    /// or `bandit SW-UCB … pulls scale0=4 eps0.1=9 … now [eps0.1 scale2]`.
    pub fn summary(&self) -> String {
        match &self.mode {
            Mode::Policy => "policy".to_string(),
            Mode::Colored { .. } => self.spec.to_string(),
            Mode::Fixed { scale, .. } => {
                let mut s = format!("{} ε={:.4}", self.spec.kind(), self.arm(0).epsilon);
                if *scale != 1.0 {
                    s += &format!(" scale={scale}");
                }
                if let ExplorationSpec::Apex { .. } = self.spec {
                    s += &format!(" (actor {}/{})", self.actor_id, self.num_actors);
                }
                s
            }
            Mode::Bandit(m) => {
                let pulls: Vec<String> = m
                    .arms
                    .iter()
                    .zip(&m.pulls)
                    .map(|(a, n)| format!("{a}={n}"))
                    .collect();
                let now: Vec<String> = m.current.iter().map(|&i| m.arms[i].to_string()).collect();
                format!(
                    "bandit {} pulls {} now [{}]",
                    m.label,
                    pulls.join(" "),
                    now.join(" ")
                )
            }
        }
    }
}
