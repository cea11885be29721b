//! Expert demonstrations: transitions of a trained policy, episode by episode, in one
//! safetensors file (format `maxent-demos-v1`) that the MaxEnt IRL reward learner reads.
//!
//! # Layout
//!
//! `N` transitions in `E` episodes, stored in order, row `i` being one env step
//! `(s_i, a_i, r_i, s'_i)`; all tensors little-endian, C order:
//!
//! | tensor | dtype | shape | what |
//! |---|---|---|---|
//! | `observations` | F32 | `[N, obs_dim]` | `s_i`, the observation the action was chosen from |
//! | `actions` | F32 | `[N, act_dim]` | `a_i` in the env's action space (a discrete action is one value holding its index) |
//! | `next_observations` | F32 | `[N, obs_dim]` | `s'_i`, the observation `step` returned (the final one at an episode's end) |
//! | `rewards` | F32 | `[N]` | the env's true reward, kept for reporting (IRL does not learn from it) |
//! | `terminated` | U8 | `[N]` | 1 when `s'_i` is terminal (no bootstrap), else 0 |
//! | `truncated` | U8 | `[N]` | 1 when the time limit cut the episode at this step (bootstrap), else 0 |
//! | `episode_starts` | I64 | `[E]` | the row of each episode's first transition: `0 = e_0 < e_1 < … < N` |
//!
//! Episode `k` is rows `episode_starts[k] .. episode_starts[k+1]` (the last one ends at `N`);
//! its last row and only its last row has `terminated` or `truncated` set.
//!
//! Metadata (all strings): `format` = `maxent-demos-v1`, `env` (Gymnasium id), `episodes`
//! (`E`), `transitions` (`N`), `mean_return` and `std_return` (population std, of the true
//! rewards); when the demos come from a checkpoint: `checkpoint` (its path), `updates` (SAC
//! updates it had done), `policy` (`deterministic` or `stochastic`), `seed` (of the env resets
//! and action draws); plus any other keys a writer adds (kept in [`Demos::extra`]).
//!
//! In Python: `d = safetensors.numpy.load_file(path)`, then episode `k` is
//! `d["observations"][d["episode_starts"][k]:...]`.
//!
//! [`Demos::load`] checks all of this and names what is wrong; [`Demos::save`] writes
//! atomically (a reader sees the old file or the new one).

use crate::env::{EnvError, VecEnv};
use crate::rng::Rng;
use crate::sac::{Sac, SacError};
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use std::collections::{BTreeMap, HashMap};
use std::ops::Range;
use std::path::Path;

/// The `format` metadata value of a demonstrations file.
pub const FORMAT: &str = "maxent-demos-v1";

/// Metadata keys this module writes itself; [`Demos::extra`] cannot override them.
const RESERVED: &[&str] = &[
    "format",
    "env",
    "episodes",
    "transitions",
    "mean_return",
    "std_return",
    "checkpoint",
    "updates",
    "policy",
    "seed",
];

/// Errors from building, reading or recording demonstrations.
#[derive(Debug, thiserror::Error)]
pub enum DemosError {
    /// The data (or a file's contents) breaks the layout; the message says how.
    #[error("{0}")]
    Invalid(String),
    /// `error` about the file at `path` (the message holds both, so there is no source chain).
    #[error("{path}: {error}")]
    File {
        path: String,
        error: Box<DemosError>,
    },
    #[error("io: {0}")]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Sac(#[from] SacError),
}

pub type Result<T> = std::result::Result<T, DemosError>;

fn invalid<T>(msg: impl Into<String>) -> Result<T> {
    Err(DemosError::Invalid(msg.into()))
}

/// Where the demonstrations came from: the policy that acted.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DemoSource {
    /// The checkpoint file (or run directory) the policy was loaded from, as given.
    pub checkpoint: String,
    /// SAC updates the policy had done.
    pub updates: u64,
    /// Whether the actions were the policy's mode (else sampled from it).
    pub deterministic: bool,
    /// Seed of the env resets and action draws.
    pub seed: u64,
}

/// Demonstrations: `len()` transitions in `num_episodes()` episodes, flat row-major arrays.
#[derive(Clone, Debug, PartialEq)]
pub struct Demos {
    /// The Gymnasium id of the environment.
    pub env_id: String,
    pub obs_dim: usize,
    pub act_dim: usize,
    /// `N × obs_dim`.
    pub observations: Vec<f32>,
    /// `N × act_dim`.
    pub actions: Vec<f32>,
    /// `N × obs_dim`.
    pub next_observations: Vec<f32>,
    /// `N`: the true env reward, for reporting only.
    pub rewards: Vec<f32>,
    /// `N`.
    pub terminated: Vec<bool>,
    /// `N`.
    pub truncated: Vec<bool>,
    /// `E`: the row of each episode's first transition.
    pub episode_starts: Vec<u64>,
    /// The policy that acted, when known.
    pub source: Option<DemoSource>,
    /// Further metadata, written and read back as is.
    pub extra: BTreeMap<String, String>,
}

/// One episode of [`Demos`], borrowed.
#[derive(Clone, Copy, Debug)]
pub struct Episode<'a> {
    /// Its index among the episodes.
    pub index: usize,
    /// Its rows in the whole arrays.
    pub start: usize,
    pub observations: &'a [f32],
    pub actions: &'a [f32],
    pub next_observations: &'a [f32],
    pub rewards: &'a [f32],
    pub terminated: &'a [bool],
    pub truncated: &'a [bool],
}

impl Episode<'_> {
    /// Its number of transitions.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// The undiscounted sum of its true rewards.
    pub fn ret(&self) -> f64 {
        self.rewards.iter().map(|&r| r as f64).sum()
    }

    /// Whether it ended in a terminal state (else the time limit cut it).
    pub fn ended_terminated(&self) -> bool {
        self.terminated.last().copied().unwrap_or(false)
    }
}

impl Demos {
    /// No transitions yet, for `env_id` with these dimensions; fill with [`Demos::push`].
    pub fn new(
        env_id: impl Into<String>,
        obs_dim: usize,
        act_dim: usize,
        source: Option<DemoSource>,
    ) -> Self {
        Self {
            env_id: env_id.into(),
            obs_dim,
            act_dim,
            observations: Vec::new(),
            actions: Vec::new(),
            next_observations: Vec::new(),
            rewards: Vec::new(),
            terminated: Vec::new(),
            truncated: Vec::new(),
            episode_starts: Vec::new(),
            source,
            extra: BTreeMap::new(),
        }
    }

    /// Appends one transition. A new episode starts at the first row and after every row with
    /// `terminated` or `truncated` set.
    pub fn push(
        &mut self,
        obs: &[f32],
        action: &[f32],
        next_obs: &[f32],
        reward: f32,
        terminated: bool,
        truncated: bool,
    ) -> Result<()> {
        if obs.len() != self.obs_dim || next_obs.len() != self.obs_dim {
            return invalid(format!(
                "observation has {} values and next observation {}, expected {}",
                obs.len(),
                next_obs.len(),
                self.obs_dim
            ));
        }
        if action.len() != self.act_dim {
            return invalid(format!(
                "action has {} values, expected {}",
                action.len(),
                self.act_dim
            ));
        }
        let n = self.len();
        if n == 0 || self.terminated[n - 1] || self.truncated[n - 1] {
            self.episode_starts.push(n as u64);
        }
        self.observations.extend_from_slice(obs);
        self.actions.extend_from_slice(action);
        self.next_observations.extend_from_slice(next_obs);
        self.rewards.push(reward);
        self.terminated.push(terminated);
        self.truncated.push(truncated);
        Ok(())
    }

    /// The number of transitions `N`.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// The number of episodes `E`.
    pub fn num_episodes(&self) -> usize {
        self.episode_starts.len()
    }

    /// The rows of each episode. Call on valid demos ([`Demos::validate`]).
    pub fn episode_ranges(&self) -> Vec<Range<usize>> {
        let n = self.len();
        self.episode_starts
            .iter()
            .enumerate()
            .map(|(k, &s)| {
                let end = self
                    .episode_starts
                    .get(k + 1)
                    .map_or(n, |&e| e as usize)
                    .min(n);
                (s as usize).min(end)..end
            })
            .collect()
    }

    /// The episodes in order. Call on valid demos ([`Demos::validate`]).
    pub fn episodes(&self) -> impl Iterator<Item = Episode<'_>> + '_ {
        self.episode_ranges()
            .into_iter()
            .enumerate()
            .map(move |(index, r)| self.episode_at(index, r))
    }

    /// Episode `index`, rows `r`.
    fn episode_at(&self, index: usize, r: Range<usize>) -> Episode<'_> {
        let (od, ad) = (self.obs_dim, self.act_dim);
        Episode {
            index,
            start: r.start,
            observations: &self.observations[r.start * od..r.end * od],
            actions: &self.actions[r.start * ad..r.end * ad],
            next_observations: &self.next_observations[r.start * od..r.end * od],
            rewards: &self.rewards[r.clone()],
            terminated: &self.terminated[r.clone()],
            truncated: &self.truncated[r],
        }
    }

    /// The undiscounted return (true rewards) of each episode.
    pub fn episode_returns(&self) -> Vec<f64> {
        self.episodes().map(|e| e.ret()).collect()
    }

    /// Mean and population standard deviation of the episode returns (0, 0 with none).
    pub fn return_stats(&self) -> (f64, f64) {
        mean_std(&self.episode_returns())
    }

    /// Checks the layout's invariants (see the module doc), naming the first one broken.
    pub fn validate(&self) -> Result<()> {
        let n = self.len();
        let (od, ad) = (self.obs_dim, self.act_dim);
        if od == 0 {
            return invalid("obs_dim is 0");
        }
        if ad == 0 {
            return invalid("act_dim is 0");
        }
        for (name, v, d) in [
            ("observations", &self.observations, od),
            ("actions", &self.actions, ad),
            ("next_observations", &self.next_observations, od),
        ] {
            if v.len() != n * d {
                return invalid(format!(
                    "{name} has {} values, expected {n} rows × {d} = {}",
                    v.len(),
                    n * d
                ));
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return invalid(format!("{name} row {} has a non-finite value", i / d));
            }
        }
        if let Some(i) = self.rewards.iter().position(|x| !x.is_finite()) {
            return invalid(format!("rewards row {i} is not finite"));
        }
        for (name, len) in [
            ("terminated", self.terminated.len()),
            ("truncated", self.truncated.len()),
        ] {
            if len != n {
                return invalid(format!("{name} has {len} rows, expected {n}"));
            }
        }
        let starts = &self.episode_starts;
        if n == 0 {
            if !starts.is_empty() {
                return invalid(format!(
                    "episode_starts has {} entries but there are no transitions",
                    starts.len()
                ));
            }
            return Ok(());
        }
        match starts.first() {
            None => return invalid(format!("{n} transitions but episode_starts is empty")),
            Some(&s) if s != 0 => {
                return invalid(format!(
                    "episode_starts[0] is {s}: the first episode must start at row 0"
                ))
            }
            _ => {}
        }
        for (k, w) in starts.windows(2).enumerate() {
            if w[1] <= w[0] {
                return invalid(format!(
                    "episode_starts is not increasing: [{k}] = {} then [{}] = {}",
                    w[0],
                    k + 1,
                    w[1]
                ));
            }
        }
        if let Some((k, &s)) = starts.iter().enumerate().find(|(_, &s)| s >= n as u64) {
            return invalid(format!(
                "episode_starts[{k}] = {s} is out of range: there are {n} transitions"
            ));
        }
        let done = |i: usize| self.terminated[i] || self.truncated[i];
        for (k, r) in self.episode_ranges().into_iter().enumerate() {
            let last = r.end - 1;
            if !done(last) {
                return invalid(format!(
                    "episode {k} (rows {}..{}) does not end in terminated or truncated",
                    r.start, r.end
                ));
            }
            if let Some(i) = (r.start..last).find(|&i| done(i)) {
                return invalid(format!(
                    "episode {k} (rows {}..{}) has terminated or truncated set at row {i}, \
                     before its last row: episode_starts does not match the end flags",
                    r.start, r.end
                ));
            }
        }
        Ok(())
    }

    /// The metadata [`Demos::save`] writes.
    pub fn metadata(&self) -> HashMap<String, String> {
        let mut m: HashMap<String, String> = self
            .extra
            .iter()
            .filter(|(k, _)| !RESERVED.contains(&k.as_str()))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        let (mean, std) = self.return_stats();
        m.insert("format".into(), FORMAT.into());
        m.insert("env".into(), self.env_id.clone());
        m.insert("episodes".into(), self.num_episodes().to_string());
        m.insert("transitions".into(), self.len().to_string());
        m.insert("mean_return".into(), mean.to_string());
        m.insert("std_return".into(), std.to_string());
        if let Some(s) = &self.source {
            m.insert("checkpoint".into(), s.checkpoint.clone());
            m.insert("updates".into(), s.updates.to_string());
            let policy = if s.deterministic {
                "deterministic"
            } else {
                "stochastic"
            };
            m.insert("policy".into(), policy.into());
            m.insert("seed".into(), s.seed.to_string());
        }
        m
    }

    /// The safetensors bytes of these demos (after [`Demos::validate`]).
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        self.validate()?;
        let n = self.len();
        let (od, ad) = (self.obs_dim, self.act_dim);
        let obs = f32_bytes(&self.observations);
        let act = f32_bytes(&self.actions);
        let next = f32_bytes(&self.next_observations);
        let rew = f32_bytes(&self.rewards);
        let term: Vec<u8> = self.terminated.iter().map(|&b| b as u8).collect();
        let trunc: Vec<u8> = self.truncated.iter().map(|&b| b as u8).collect();
        let starts: Vec<u8> = self
            .episode_starts
            .iter()
            .flat_map(|&s| (s as i64).to_le_bytes())
            .collect();
        let e = self.num_episodes();
        let tensors = vec![
            ("observations", view(Dtype::F32, vec![n, od], &obs)?),
            ("actions", view(Dtype::F32, vec![n, ad], &act)?),
            ("next_observations", view(Dtype::F32, vec![n, od], &next)?),
            ("rewards", view(Dtype::F32, vec![n], &rew)?),
            ("terminated", view(Dtype::U8, vec![n], &term)?),
            ("truncated", view(Dtype::U8, vec![n], &trunc)?),
            ("episode_starts", view(Dtype::I64, vec![e], &starts)?),
        ];
        safetensors::serialize(tensors, Some(self.metadata()))
            .map_err(|e| DemosError::Invalid(format!("serializing: {e}")))
    }

    /// Reads demos from safetensors bytes, checking the whole layout.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let (_, header) = SafeTensors::read_metadata(bytes)
            .map_err(|e| DemosError::Invalid(format!("not a safetensors file: {e}")))?;
        let meta = header.metadata().clone().unwrap_or_default();
        match meta.get("format") {
            Some(f) if f == FORMAT => {}
            Some(f) => return invalid(format!("format is {f:?}, expected {FORMAT:?}")),
            None => return invalid(format!("no \"format\" metadata: not a {FORMAT} file")),
        }
        let st = SafeTensors::deserialize(bytes)
            .map_err(|e| DemosError::Invalid(format!("not a safetensors file: {e}")))?;
        let get = |name: &str, dtype: Dtype, rank: usize| -> Result<TensorView<'_>> {
            let t = st
                .tensor(name)
                .map_err(|_| DemosError::Invalid(format!("missing tensor {name}")))?;
            if t.dtype() != dtype {
                return invalid(format!(
                    "tensor {name} has dtype {:?}, expected {dtype:?}",
                    t.dtype()
                ));
            }
            if t.shape().len() != rank {
                return invalid(format!(
                    "tensor {name} has shape {:?}, expected {rank} dimensions",
                    t.shape()
                ));
            }
            Ok(t)
        };
        let obs = get("observations", Dtype::F32, 2)?;
        let (n, od) = (obs.shape()[0], obs.shape()[1]);
        let act = get("actions", Dtype::F32, 2)?;
        let ad = act.shape()[1];
        // An empty tensor may declare any width: bound it before networks are sized from it.
        for (what, d) in [("observation", od), ("action", ad)] {
            crate::limits::at_most(&format!("the {what} dimension"), d, crate::limits::MAX_DIM)
                .map_err(DemosError::Invalid)?;
        }
        let next = get("next_observations", Dtype::F32, 2)?;
        let rew = get("rewards", Dtype::F32, 1)?;
        let term = get("terminated", Dtype::U8, 1)?;
        let trunc = get("truncated", Dtype::U8, 1)?;
        let starts = get("episode_starts", Dtype::I64, 1)?;
        for (name, t, want) in [
            ("actions", &act, vec![n, ad]),
            ("next_observations", &next, vec![n, od]),
            ("rewards", &rew, vec![n]),
            ("terminated", &term, vec![n]),
            ("truncated", &trunc, vec![n]),
        ] {
            if t.shape() != want.as_slice() {
                return invalid(format!(
                    "tensor {name} has shape {:?}, expected {want:?} (observations has {n} rows)",
                    t.shape()
                ));
            }
        }
        let flags = |name: &str, t: &TensorView<'_>| -> Result<Vec<bool>> {
            t.data()
                .iter()
                .enumerate()
                .map(|(i, &b)| match b {
                    0 => Ok(false),
                    1 => Ok(true),
                    other => invalid(format!("{name} row {i} is {other}, expected 0 or 1")),
                })
                .collect()
        };
        let episode_starts = starts
            .data()
            .chunks_exact(8)
            .enumerate()
            .map(|(k, c)| {
                let s = i64::from_le_bytes(c.try_into().expect("chunks of 8"));
                u64::try_from(s)
                    .map_err(|_| DemosError::Invalid(format!("episode_starts[{k}] = {s} < 0")))
            })
            .collect::<Result<Vec<u64>>>()?;
        let r = |key: &str| meta.get(key).map(String::as_str);
        let env_id = r("env")
            .ok_or_else(|| DemosError::Invalid("metadata has no \"env\"".into()))?
            .to_string();
        let source = match r("checkpoint") {
            None => None,
            Some(ckpt) => Some(DemoSource {
                checkpoint: ckpt.to_string(),
                updates: parse(&meta, "updates")?,
                deterministic: match r("policy") {
                    Some("deterministic") => true,
                    Some("stochastic") => false,
                    Some(other) => {
                        return invalid(format!(
                            "metadata \"policy\" is {other:?}, expected \"deterministic\" or \
                             \"stochastic\""
                        ))
                    }
                    None => return invalid("metadata has a \"checkpoint\" but no \"policy\""),
                },
                seed: parse(&meta, "seed")?,
            }),
        };
        let extra = meta
            .iter()
            .filter(|(k, _)| !RESERVED.contains(&k.as_str()))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        let d = Demos {
            env_id,
            obs_dim: od,
            act_dim: ad,
            observations: f32_vec(obs.data()),
            actions: f32_vec(act.data()),
            next_observations: f32_vec(next.data()),
            rewards: f32_vec(rew.data()),
            terminated: flags("terminated", &term)?,
            truncated: flags("truncated", &trunc)?,
            episode_starts,
            source,
            extra,
        };
        d.validate()?;
        for (key, have) in [("episodes", d.num_episodes()), ("transitions", d.len())] {
            if let Some(v) = r(key) {
                let want: usize = parse(&meta, key)?;
                if want != have {
                    return invalid(format!(
                        "metadata says {key} = {v} but the tensors hold {have}"
                    ));
                }
            }
        }
        Ok(d)
    }

    /// Writes the demos to `path` atomically (temporary file, fsync, rename).
    pub fn save(&self, path: &Path) -> Result<()> {
        let bytes = self.to_bytes().map_err(|e| in_file(path, e))?;
        crate::sac::checkpoint::write_atomic(path, &bytes).map_err(|e| match e {
            SacError::Io(io) => in_file(path, DemosError::Io(io)),
            other => in_file(path, DemosError::Sac(other)),
        })
    }

    /// Reads and validates the demos at `path`; errors name the file and what is wrong.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| in_file(path, DemosError::Io(e)))?;
        Self::from_bytes(&bytes).map_err(|e| in_file(path, e))
    }
}

/// Runs `episodes` episodes of `env` (its first copy; a one-copy env is what this wants) with
/// `sac`'s policy and records every transition.
///
/// The copy is reset from the seed of `rng.fork(0)` and later episodes continue its stream
/// (autoreset); stochastic actions draw from `rng.fork(1)`, so the same seed starts the same
/// episodes whether the actions are deterministic or not. `on_episode` sees each finished
/// episode (for progress). The actions are what `sac` returns, in the env's action space.
pub fn record(
    sac: &Sac,
    env: &mut dyn VecEnv,
    episodes: usize,
    deterministic: bool,
    rng: &mut Rng,
    source: Option<DemoSource>,
    mut on_episode: impl FnMut(&Episode<'_>),
) -> Result<Demos> {
    let obs_dim = env.observation_space().flat_dim();
    let act_dim = env.action_space().flat_dim();
    if env.num_envs() != 1 {
        return invalid(format!(
            "recording wants one copy of {}, not {}",
            env.id(),
            env.num_envs()
        ));
    }
    if sac.obs_dim() != obs_dim || sac.act_dim() != act_dim {
        return invalid(format!(
            "the policy takes {} observation values and gives {} action values, but {} has {} \
             and {}",
            sac.obs_dim(),
            sac.act_dim(),
            env.id(),
            obs_dim,
            act_dim
        ));
    }
    let mut reset_seed = rng.fork_seed(0);
    let mut act_rng = rng.fork(1);
    let mut demos = Demos::new(env.id(), obs_dim, act_dim, source);
    // An env that never ends would never finish: cut it at its own limit, or at a million.
    let limit = env.max_episode_steps().unwrap_or(1_000_000).max(1);
    let mut obs = env.reset(&[reset_seed])?;
    for k in 0..episodes {
        let mut steps = 0usize;
        loop {
            let a = sac.act(&obs, deterministic, &mut act_rng)?;
            let s = env.step(&a)?;
            steps += 1;
            let cut = !s.done(0) && steps >= limit;
            let truncated = s.truncated[0] || cut;
            demos.push(
                &obs,
                &a,
                &s.next_obs,
                s.rewards[0],
                s.terminated[0],
                truncated,
            )?;
            obs = s.obs;
            if cut {
                reset_seed = Rng::seed(reset_seed).next_u64();
                obs = env.reset(&[reset_seed])?;
            }
            if s.terminated[0] || truncated {
                break;
            }
        }
        let start = demos.episode_starts[k] as usize;
        on_episode(&demos.episode_at(k, start..demos.len()));
    }
    Ok(demos)
}

/// Mean and population standard deviation (0, 0 for no values).
pub fn mean_std(xs: &[f64]) -> (f64, f64) {
    if xs.is_empty() {
        return (0.0, 0.0);
    }
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
    (mean, var.sqrt())
}

fn in_file(path: &Path, e: DemosError) -> DemosError {
    DemosError::File {
        path: path.display().to_string(),
        error: Box::new(e),
    }
}

fn parse<T: std::str::FromStr>(meta: &HashMap<String, String>, key: &str) -> Result<T> {
    let v = meta
        .get(key)
        .ok_or_else(|| DemosError::Invalid(format!("metadata has no {key:?}")))?;
    v.parse()
        .map_err(|_| DemosError::Invalid(format!("metadata {key:?} = {v:?} does not parse")))
}

fn view(dtype: Dtype, shape: Vec<usize>, data: &[u8]) -> Result<TensorView<'_>> {
    TensorView::new(dtype, shape, data).map_err(|e| DemosError::Invalid(e.to_string()))
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn f32_vec(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().expect("chunks of 4")))
        .collect()
}
