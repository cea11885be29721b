//! Soft Actor-Critic (Haarnoja et al. 2018), continuous and discrete.
//!
//! - `config`: every knob and its default.
//! - `squash`: the tanh-squashed Gaussian head (sampling, stable log-prob, its gradient).
//! - `continuous` / `discrete`: the networks and the update step, one place each, with the
//!   paper's equations in the code.
//! - `checkpoint`: safetensors files holding everything an update needs to resume.
//!
//! [`Sac`] is what the rest of maxent holds: either variant behind one interface.

pub mod checkpoint;
pub mod config;
pub mod continuous;
pub mod discrete;
pub mod squash;

pub use config::{EntCoef, SacConfig};
pub use continuous::ContinuousSac;
pub use discrete::DiscreteSac;

use crate::batch::Batch;
use crate::rng::Rng;
use crate::space::Space;
use candle_core::{Device, Tensor};
use std::collections::HashMap;

/// Errors from building, updating or loading a SAC agent.
#[derive(Debug, thiserror::Error)]
pub enum SacError {
    /// A weight is NaN or infinite: such weights are never published or checkpointed.
    #[error("tensor {0} holds NaN or infinite values; not written")]
    NonFinite(String),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error("{0}")]
    Config(String),
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    #[error("io: {0}")]
    Io(#[from] std::io::Error),
}

pub type Result<T> = std::result::Result<T, SacError>;

/// What one update measured.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateStats {
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub alpha: f64,
    /// The temperature's loss, log α · (H − H̄) before its step (SB3's `train/ent_coef_loss`;
    /// 0 with a fixed α).
    pub alpha_loss: f64,
    /// −mean log π over the batch.
    pub entropy: f64,
    pub q_mean: f64,
    /// Set when the update was skipped because something in it was not finite: what it was
    /// (`"batch"`, `"entropy"`, `"target"`, `"critic loss"`, `"policy loss"`). A skipped update
    /// changes no weight, no optimiser moment and not α, and does not count in
    /// [`Sac::updates`]; the other fields are then 0 but `alpha` (the current α).
    pub skipped: Option<&'static str>,
}

impl UpdateStats {
    /// The stats of an update skipped at `stage`, α being `alpha`.
    pub(crate) fn skipped(stage: &'static str, alpha: f64) -> Self {
        Self {
            alpha,
            skipped: Some(stage),
            ..Self::default()
        }
    }
}

/// The name of the first tensor of `tensors` that holds a NaN or an infinity, if any.
pub fn first_non_finite(tensors: &[(String, Tensor)]) -> Result<Option<String>> {
    for (name, t) in tensors {
        let v = t
            .flatten_all()?
            .to_dtype(candle_core::DType::F64)?
            .to_vec1::<f64>()?;
        if v.iter().any(|x| !x.is_finite()) {
            return Ok(Some(name.clone()));
        }
    }
    Ok(None)
}

/// A SAC agent for a box or a discrete action space.
#[derive(Debug)]
pub enum Sac {
    Continuous(ContinuousSac),
    Discrete(DiscreteSac),
}

impl Sac {
    /// A fresh agent for these spaces, initialised from `rng`.
    pub fn new(
        cfg: SacConfig,
        obs_space: &Space,
        act_space: &Space,
        rng: &mut Rng,
        device: &Device,
    ) -> Result<Self> {
        cfg.validate().map_err(|e| SacError::Config(e.0))?;
        let obs_dim = match obs_space {
            Space::Box { low, .. } => low.len(),
            Space::Discrete { .. } => {
                return Err(SacError::Config(
                    "discrete observation spaces are not supported; one-hot them into a box".into(),
                ))
            }
        };
        Ok(match act_space {
            Space::Box { low, high } => Sac::Continuous(ContinuousSac::new(
                cfg,
                obs_dim,
                low.clone(),
                high.clone(),
                rng,
                device,
            )?),
            Space::Discrete { n } => {
                Sac::Discrete(DiscreteSac::new(cfg, obs_dim, *n, rng, device)?)
            }
        })
    }

    /// A fresh agent shaped as the checkpoint or policy metadata `meta` says (`kind`, dims,
    /// action bounds or count, `sac_config`), its weights not loaded yet: the agent to call
    /// [`Sac::load_state`] or [`Sac::load_policy_bytes`] on. Initialised from a fixed seed.
    pub fn from_metadata(meta: &HashMap<String, String>, device: &Device) -> Result<Self> {
        let r = checkpoint::MetaReader(meta);
        let cfg: SacConfig = serde_json::from_str(r.get("sac_config")?)
            .map_err(|e| SacError::Checkpoint(format!("sac_config: {e}")))?;
        let obs_dim: usize = checkpoint::parse_meta(&r, "obs_dim")?;
        crate::limits::at_most("obs_dim", obs_dim, crate::limits::MAX_DIM)
            .map_err(SacError::Checkpoint)?;
        let obs_space = Space::Box {
            low: vec![f32::NEG_INFINITY; obs_dim],
            high: vec![f32::INFINITY; obs_dim],
        };
        let bounds = |key: &str| -> Result<Vec<f32>> {
            serde_json::from_str(r.get(key)?)
                .map_err(|e| SacError::Checkpoint(format!("{key}: {e}")))
        };
        let act_space = match r.get("kind")? {
            "continuous" => {
                // serde has already read the lists: their length is bounded by the metadata's.
                let (low, high) = (bounds("action_low")?, bounds("action_high")?);
                crate::limits::at_most("the action dimension", low.len(), crate::limits::MAX_DIM)
                    .map_err(SacError::Checkpoint)?;
                Space::Box { low, high }
            }
            "discrete" => Space::Discrete {
                n: crate::limits::at_most(
                    "n_actions",
                    checkpoint::parse_meta(&r, "n_actions")?,
                    crate::limits::MAX_ACTIONS,
                )
                .map_err(SacError::Checkpoint)?,
            },
            other => {
                return Err(SacError::Checkpoint(format!(
                    "unknown agent kind {other:?}"
                )))
            }
        };
        // The largest network either kind builds from these sizes (inputs s and a, outputs 2 per
        // action dimension or one per discrete action), checked before anything is built.
        let act = match act_space {
            Space::Discrete { n } => n,
            Space::Box { .. } => act_space.flat_dim(),
        };
        let mut sizes = vec![obs_dim + act];
        sizes.extend(&cfg.hidden);
        sizes.push(2 * act);
        crate::limits::mlp("the checkpoint's networks", &sizes).map_err(SacError::Checkpoint)?;
        Sac::new(cfg, &obs_space, &act_space, &mut Rng::seed(0), device)
    }

    /// The policy of [`Sac::policy_bytes`] as an agent that can act (its critics are fresh
    /// and untrained: use it for acting only). Also takes a whole checkpoint file's bytes.
    pub fn from_policy_bytes(bytes: &[u8], device: &Device) -> Result<Self> {
        let meta = policy_metadata(bytes)?;
        let mut sac = Sac::from_metadata(&meta, device)?;
        sac.load_policy_bytes(bytes)?;
        if let Ok(updates) =
            checkpoint::parse_meta::<u64>(&checkpoint::MetaReader(&meta), "updates")
        {
            match &mut sac {
                Sac::Continuous(s) => s.updates = updates,
                Sac::Discrete(s) => s.updates = updates,
            }
        }
        Ok(sac)
    }

    /// Actions (`n × act_dim`, in the env's action space) for `n` observations `obs` (`n × obs_dim`).
    pub fn act(&self, obs: &[f32], deterministic: bool, rng: &mut Rng) -> Result<Vec<f32>> {
        match self {
            Sac::Continuous(s) => s.act(obs, deterministic, rng),
            Sac::Discrete(s) => s.act(obs, deterministic, rng),
        }
    }

    /// [`Sac::act`] (the same actions from the same draws) together with log π(a|s) per row:
    /// for a box, the tanh-squashed Gaussian log-density SAC's losses use (of the action in
    /// [−1, 1]; at the mode when deterministic); for discrete, the log softmax of the index.
    pub fn act_with_log_prob(
        &self,
        obs: &[f32],
        deterministic: bool,
        rng: &mut Rng,
    ) -> Result<(Vec<f32>, Vec<f32>)> {
        match self {
            Sac::Continuous(s) => s.act_with_log_prob(obs, deterministic, rng),
            Sac::Discrete(s) => s.act_with_log_prob(obs, deterministic, rng),
        }
    }

    /// log π(a|s) of given actions (`n × act_dim`, env space) for `obs`, as
    /// [`ContinuousSac::log_prob`]; box actions only.
    pub fn log_prob(&self, obs: &[f32], act: &[f32]) -> Result<Vec<f32>> {
        match self {
            Sac::Continuous(s) => s.log_prob(obs, act),
            Sac::Discrete(_) => Err(SacError::Config(
                "log_prob of given actions is for box actions".into(),
            )),
        }
    }

    /// Flat dimension of one observation row.
    pub fn obs_dim(&self) -> usize {
        match self {
            Sac::Continuous(s) => s.obs_dim,
            Sac::Discrete(s) => s.obs_dim,
        }
    }

    /// Flat dimension of one action row as `act` returns it (1 for a discrete index).
    pub fn act_dim(&self) -> usize {
        match self {
            Sac::Continuous(s) => s.act_dim,
            Sac::Discrete(_) => 1,
        }
    }

    /// Actions with the policy's exploration noise scaled by `scale` (finite, ≥ 0): the Gaussian
    /// σ multiplied by `scale` for a box, the softmax temperature for discrete actions. 1 is
    /// exactly `act(obs, false, rng)`, 0 exactly `act(obs, true, rng)` (and draws nothing).
    pub fn act_scaled(&self, obs: &[f32], scale: f64, rng: &mut Rng) -> Result<Vec<f32>> {
        match self {
            Sac::Continuous(s) => s.act_scaled(obs, scale, rng),
            Sac::Discrete(s) => s.act_scaled(obs, scale, rng),
        }
    }

    /// Actions from given standard-normal draws `eps` (`n × act_dim`) in place of the policy's
    /// white noise: a = tanh(μ + σ·ε) in env space ([`ContinuousSac::act_with_noise`]). Only a
    /// box action space has a Gaussian to put them in; a discrete one is refused.
    pub fn act_with_noise(&self, obs: &[f32], eps: &[f32]) -> Result<Vec<f32>> {
        match self {
            Sac::Continuous(s) => s.act_with_noise(obs, eps),
            Sac::Discrete(_) => Err(SacError::Config(
                "colored noise needs a box action space (a discrete policy has no Gaussian to \
                 correlate); use policy, eps or a bandit"
                    .into(),
            )),
        }
    }

    /// |TD error| per transition of the last completed update (empty before one): what
    /// prioritized replay takes back as priorities. Importance weights in `batch.weights`
    /// (empty: uniform) weight each transition's critic loss.
    pub fn td_errors(&self) -> &[f32] {
        match self {
            Sac::Continuous(s) => &s.td_errors,
            Sac::Discrete(s) => &s.td_errors,
        }
    }

    /// One gradient step on `batch` (actions in the env's action space).
    pub fn update(&mut self, batch: &Batch, rng: &mut Rng) -> Result<UpdateStats> {
        match self {
            Sac::Continuous(s) => s.update(batch, rng),
            Sac::Discrete(s) => s.update(batch, rng),
        }
    }

    /// The same update with candle's autograd computing the gradients (continuous actions
    /// only; `maxent bench sac --autograd` times it against [`Sac::update`]).
    pub fn update_autograd(&mut self, batch: &Batch, rng: &mut Rng) -> Result<UpdateStats> {
        match self {
            Sac::Continuous(s) => s.update_autograd(batch, rng),
            Sac::Discrete(_) => Err(SacError::Config(
                "the autograd update is written for continuous actions only".into(),
            )),
        }
    }

    /// Run the twin critics' work on two threads (same results, about twice the matmul rate
    /// when a second core is free).
    pub fn set_parallel(&mut self, parallel: bool) {
        match self {
            Sac::Continuous(s) => s.parallel = parallel,
            Sac::Discrete(s) => s.parallel = parallel,
        }
    }

    /// With [`Sac::set_parallel`], compute the policy's gradient beside the critics' (from the
    /// critics before their step) instead of after their step: both threads busy through the
    /// whole update, and results that differ from the sequential order. The discrete update
    /// takes the critics' values from their own forward passes, so it also saves the two
    /// forward passes the policy's step otherwise makes through the stepped critics.
    pub fn set_overlap(&mut self, overlap: bool) {
        match self {
            Sac::Continuous(s) => s.overlap = overlap,
            Sac::Discrete(s) => s.overlap = overlap,
        }
    }

    /// Updates done so far.
    pub fn updates(&self) -> u64 {
        match self {
            Sac::Continuous(s) => s.updates,
            Sac::Discrete(s) => s.updates,
        }
    }

    pub fn config(&self) -> &SacConfig {
        match self {
            Sac::Continuous(s) => &s.cfg,
            Sac::Discrete(s) => &s.cfg,
        }
    }

    /// The current temperature α.
    pub fn alpha(&self) -> f64 {
        match self {
            Sac::Continuous(s) => s.temperature.alpha(),
            Sac::Discrete(s) => s.temperature.alpha(),
        }
    }

    /// Every tensor of the agent's state by its checkpoint name (see `checkpoint`).
    pub fn named_tensors(&self) -> Result<Vec<(String, Tensor)>> {
        match self {
            Sac::Continuous(s) => s.named_tensors(),
            Sac::Discrete(s) => s.named_tensors(),
        }
    }

    /// The scalar state (counters, α and its optimizer) as checkpoint metadata.
    pub fn metadata(&self) -> HashMap<String, String> {
        match self {
            Sac::Continuous(s) => s.metadata(),
            Sac::Discrete(s) => s.metadata(),
        }
    }

    /// The policy alone (`actor.*` tensors in checkpoint layout, plus the metadata), as
    /// safetensors bytes: what the learner broadcasts to actors and clients.
    pub fn policy_bytes(&self) -> Result<Vec<u8>> {
        let tensors: Vec<(String, Tensor)> = self
            .named_tensors()?
            .into_iter()
            .filter(|(k, _)| k.starts_with("actor."))
            .map(|(k, t)| Ok((k, t.to_device(&Device::Cpu)?)))
            .collect::<Result<_>>()?;
        // Never a policy that acts with NaNs.
        if let Some(name) = first_non_finite(&tensors)? {
            return Err(SacError::NonFinite(name));
        }
        let mut meta = self.metadata();
        meta.insert("format".into(), checkpoint::FORMAT.into());
        meta.insert("contents".into(), "policy".into());
        safetensors::serialize(tensors, Some(meta)).map_err(|e| SacError::Checkpoint(e.to_string()))
    }

    /// Copies `src`'s policy network into this agent's in place, and its update count: how
    /// `maxent train` refreshes the copy it acts with while `src` is updated on another
    /// thread. Both must have the same kind and shapes (this one made by
    /// [`Sac::from_policy_bytes`] of `src`'s, say).
    pub fn copy_policy_from(&mut self, src: &Sac) -> Result<()> {
        let (dst_actor, src_actor, updates) = match (&mut *self, src) {
            (Sac::Continuous(d), Sac::Continuous(s)) => (&mut d.actor, &s.actor, &mut d.updates),
            (Sac::Discrete(d), Sac::Discrete(s)) => (&mut d.actor, &s.actor, &mut d.updates),
            _ => {
                return Err(SacError::Config(
                    "copying a policy between a box and a discrete agent".into(),
                ))
            }
        };
        let shapes = |m: &crate::nn::Mlp| -> Vec<Vec<usize>> {
            m.params().iter().map(|t| t.dims().to_vec()).collect()
        };
        if shapes(dst_actor) != shapes(src_actor) {
            return Err(SacError::Config(
                "copying a policy between networks of other shapes".into(),
            ));
        }
        // τ = 1: target ← 0·target + source, in place (both finite: update() never leaves a
        // non-finite weight).
        crate::nn::polyak_update(dst_actor.params_mut(), src_actor.params(), 1.0)?;
        *updates = src.updates();
        Ok(())
    }

    /// Replaces the policy network with one from [`Sac::policy_bytes`] (dims must match).
    pub fn load_policy_bytes(&mut self, bytes: &[u8]) -> Result<()> {
        let device = match self {
            Sac::Continuous(s) => s.device.clone(),
            Sac::Discrete(s) => s.device.clone(),
        };
        let tensors = candle_core::safetensors::load_buffer(bytes, &device)?;
        let actor = match self {
            Sac::Continuous(s) => &mut s.actor,
            Sac::Discrete(s) => &mut s.actor,
        };
        checkpoint::load_mlp("actor", actor, &tensors)
    }

    /// Restores the state written by [`Sac::named_tensors`] and [`Sac::metadata`].
    pub fn load_state(
        &mut self,
        tensors: &HashMap<String, Tensor>,
        meta: &HashMap<String, String>,
    ) -> Result<()> {
        match self {
            Sac::Continuous(s) => s.load_state(tensors, meta),
            Sac::Discrete(s) => s.load_state(tensors, meta),
        }
    }
}

/// The metadata of a safetensors file (policy bytes or a whole checkpoint) without loading
/// its tensors: cheap, it reads the header alone.
pub fn policy_metadata(bytes: &[u8]) -> Result<HashMap<String, String>> {
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| SacError::Checkpoint(format!("policy weights: {e}")))?;
    Ok(header.metadata().clone().unwrap_or_default())
}

/// α and its learning rule, shared by both variants.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Temperature {
    pub log_alpha: f64,
    pub learn: bool,
    pub target_entropy: f64,
    pub opt: crate::nn::ScalarAdam,
}

impl Temperature {
    pub fn new(ent: EntCoef, target_entropy: f64) -> Self {
        let (init, learn) = match ent {
            EntCoef::Auto { init } => (init, true),
            EntCoef::Fixed { value } => (value, false),
        };
        Self {
            log_alpha: init.ln(),
            learn,
            target_entropy,
            opt: Default::default(),
        }
    }

    pub fn alpha(&self) -> f64 {
        self.log_alpha.exp()
    }

    /// The temperature's loss J(α) = log α · (H − H̄) at the current α (0 when α is fixed).
    pub fn loss(&self, entropy: f64) -> f64 {
        if self.learn {
            self.log_alpha * (entropy - self.target_entropy)
        } else {
            0.0
        }
    }

    /// One step on J(α) = log α · (H − H̄), where H is the batch's entropy estimate and H̄ the
    /// target: ∂J/∂log α = H − H̄, so α rises when the entropy is below target.
    /// Returns the α to use in this update's losses (the value before the step, detached).
    pub fn step(&mut self, adam: &crate::nn::AdamConfig, entropy: f64) -> f64 {
        let alpha = self.alpha();
        if self.learn {
            self.log_alpha = self
                .opt
                .step(adam, self.log_alpha, entropy - self.target_entropy);
        }
        alpha
    }
}

/// Runs `fa` and `fb`, on two threads when `parallel` (the twin critics' work is independent:
/// the same operations in the same order either way, so results are identical).
pub(crate) fn join<A: Send, B: Send>(
    parallel: bool,
    fa: impl FnOnce() -> A + Send,
    fb: impl FnOnce() -> B + Send,
) -> (A, B) {
    if !parallel {
        let a = fa();
        return (a, fb());
    }
    // Two persistent threads: gemm keeps per-thread packing buffers, which a fresh thread per
    // call would allocate and fault in every time.
    static POOL: std::sync::OnceLock<Option<rayon::ThreadPool>> = std::sync::OnceLock::new();
    let pool = POOL.get_or_init(|| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .thread_name(|i| format!("sac-critic-{i}"))
            .build()
            .ok()
    });
    match pool {
        Some(p) => p.install(|| rayon::join(fa, fb)),
        None => {
            let a = fa();
            (a, fb())
        }
    }
}

/// The end of both updates' critic step: each critic's Adam step with its own gradients, on
/// two threads with `parallel`.
pub(crate) fn step_critics(
    q: &mut [crate::nn::Mlp; 2],
    opt: &mut [crate::nn::Adam; 2],
    grads: [&[Tensor]; 2],
    parallel: bool,
) -> Result<()> {
    let ([q0, q1], [o0, o1]) = (q, opt);
    let (r0, r1) = join(
        parallel,
        || o0.step(q0.params_mut(), grads[0]),
        || o1.step(q1.params_mut(), grads[1]),
    );
    r0?;
    r1?;
    Ok(())
}

/// Per transition, ½(|Q0 − y| + |Q1 − y|) into `out` (its buffer reused from update to
/// update): the |TD error| both updates leave for prioritized replay.
pub(crate) fn td_errors(q0: &[f32], q1: &[f32], y: &[f32], out: &mut Vec<f32>) {
    out.clear();
    out.extend((0..y.len()).map(|i| 0.5 * ((q0[i] - y[i]).abs() + (q1[i] - y[i]).abs())));
}

/// Step 5 of both updates: after update number `updates`, every `target_update_interval`
/// updates, Polyak-average each twin critic into its target network with `tau`.
pub(crate) fn update_targets(
    targets: &mut [crate::nn::Mlp; 2],
    q: &[crate::nn::Mlp; 2],
    updates: u64,
    cfg: &SacConfig,
) -> Result<()> {
    if updates.is_multiple_of(cfg.target_update_interval as u64) {
        for (t, s) in targets.iter_mut().zip(q) {
            crate::nn::polyak_update(t.params_mut(), s.params(), cfg.tau as f32)?;
        }
    }
    Ok(())
}

/// Host copy of a tensor as a flat `Vec<f32>`.
pub(crate) fn host(t: &Tensor) -> Result<Vec<f32>> {
    Ok(t.flatten_all()?.to_vec1::<f32>()?)
}

/// What the update tests of both agents compare their networks with.
#[cfg(test)]
pub(crate) mod test_nets {
    use super::host;
    use crate::nn::Mlp;

    /// Every parameter of `m`, flattened in params order.
    pub(crate) fn flat(m: &Mlp) -> Vec<f32> {
        m.params()
            .into_iter()
            .flat_map(|t| host(t).unwrap())
            .collect()
    }

    /// Two agents' twin critics (`q`) and their targets (`targets`) are bit-identical.
    pub(crate) fn assert_same_critics(q: [&[Mlp; 2]; 2], targets: [&[Mlp; 2]; 2]) {
        for k in 0..2 {
            assert_eq!(flat(&q[0][k]), flat(&q[1][k]), "critic {k}");
            assert_eq!(flat(&targets[0][k]), flat(&targets[1][k]), "target {k}");
        }
    }

    /// More than half of the weights of `a` and `b` differ.
    pub(crate) fn assert_mostly_moved(a: &Mlp, b: &Mlp) {
        let (a, b) = (flat(a), flat(b));
        let moved = a.iter().zip(&b).filter(|(x, y)| x != y).count();
        assert!(moved > a.len() / 2, "{moved} of {} weights differ", a.len());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 3-observation agent with 16-8 networks and `act` actions.
    fn small_agent(act: &Space) -> Sac {
        let cfg = SacConfig {
            hidden: vec![16, 8],
            ..Default::default()
        };
        let obs = Space::Box {
            low: vec![-1.0; 3],
            high: vec![1.0; 3],
        };
        Sac::new(cfg, &obs, act, &mut Rng::seed(4), &Device::Cpu).unwrap()
    }

    /// An agent rebuilt from its policy bytes acts exactly as the original.
    #[test]
    fn from_policy_bytes_acts_like_the_original() {
        for act in [
            Space::Box {
                low: vec![-2.0],
                high: vec![2.0],
            },
            Space::Discrete { n: 3 },
        ] {
            let s = small_agent(&act);
            let bytes = s.policy_bytes().unwrap();
            let t = Sac::from_policy_bytes(&bytes, &Device::Cpu).unwrap();
            assert_eq!((t.obs_dim(), t.act_dim()), (s.obs_dim(), s.act_dim()));
            let x = Rng::seed(5).normal_vec_f32(3 * 7);
            for det in [true, false] {
                assert_eq!(
                    s.act_with_log_prob(&x, det, &mut Rng::seed(6)).unwrap(),
                    t.act_with_log_prob(&x, det, &mut Rng::seed(6)).unwrap()
                );
            }
        }
        assert!(Sac::from_policy_bytes(b"not safetensors", &Device::Cpu).is_err());
    }

    /// Metadata that declares absurd sizes is refused before anything is allocated from it.
    #[test]
    fn absurd_sizes_in_metadata_are_refused() {
        let s = small_agent(&Space::Discrete { n: 3 });
        let meta = policy_metadata(&s.policy_bytes().unwrap()).unwrap();
        assert!(Sac::from_metadata(&meta, &Device::Cpu).is_ok());
        let with = |k: &str, v: String| {
            let mut m = meta.clone();
            m.insert(k.into(), v);
            Sac::from_metadata(&m, &Device::Cpu)
                .err()
                .map(|e| e.to_string())
        };
        let e = with("obs_dim", (1u64 << 40).to_string()).unwrap();
        assert!(e.contains("obs_dim") && e.contains("over the limit"), "{e}");
        let e = with("n_actions", (1u64 << 40).to_string()).unwrap();
        assert!(e.contains("n_actions"), "{e}");
        let mut c: serde_json::Value = serde_json::from_str(&meta["sac_config"]).unwrap();
        c["hidden"] = serde_json::json!([1 << 20, 1 << 20]);
        let e = with("sac_config", c.to_string()).unwrap();
        assert!(e.contains("over the limit"), "{e}");
        c["hidden"] = serde_json::json!(vec![8; 500]);
        let e = with("sac_config", c.to_string()).unwrap();
        assert!(e.contains("layers"), "{e}");
    }

    #[test]
    fn alpha_rises_when_entropy_is_below_target() {
        let adam = crate::nn::AdamConfig::default();
        let mut t = Temperature::new(EntCoef::Auto { init: 1.0 }, -1.0);
        let a0 = t.alpha();
        for _ in 0..10 {
            t.step(&adam, -3.0);
        }
        assert!(t.alpha() > a0, "{} <= {a0}", t.alpha());
        let a1 = t.alpha();
        for _ in 0..30 {
            t.step(&adam, 2.0);
        }
        assert!(t.alpha() < a1);
        let mut f = Temperature::new(EntCoef::Fixed { value: 0.2 }, -1.0);
        f.step(&adam, -3.0);
        assert!((f.alpha() - 0.2).abs() < 1e-12);
    }
}
