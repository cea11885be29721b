//! Sample-based maximum-entropy IRL for continuous control: an AIRL-style discriminator whose
//! logit is the learned reward.
//!
//! The tabular learner ([`super::learn`]) computes the partition function exactly. With
//! continuous states and actions it has to be estimated from samples, and adversarial IRL
//! (Fu et al. 2018, after Finn et al. 2016's link between guided cost learning and GANs) does
//! so with a classifier. The discriminator is
//!
//! ```text
//! D(s,a) = exp f(s,a) / (exp f(s,a) + π(a|s))      (structured: log π given)
//! D(s,a) = σ(f(s,a))                               (plain logit: no log π)
//! ```
//!
//! trained to tell expert transitions (label 1) from the agent's (label 0) with the logistic
//! loss, i.e. on the logit `g = f − log π` (or `g = f`). At its optimum for the structured
//! form, `f` is the soft advantage of the expert's reward — the MaxEnt IRL reward up to
//! shaping — and `log D − log(1 − D) = f − log π`, so an entropy-regularized learner (SAC)
//! trained on `r = f` optimizes the MaxEnt objective under the learned reward. With the plain
//! logit, `g` estimates `log ρ_E − log ρ_π` of the two occupancies and `r = g` rewards the
//! agent for moving its occupancy toward the expert's.
//!
//! With AIRL's shaping term ([`Discriminator::with_shaping`]) the logit is
//!
//! ```text
//! g(s,a,s′) = f(s) + γ(1 − terminated)·h(s′) − h(s) − log π(a|s)
//! ```
//!
//! with a second state-only network `h`, the potential: Fu et al. (2018) show that with a
//! state-only `f` and deterministic dynamics, `f` then recovers the expert's reward up to a
//! constant while `h` takes the soft value, so the reward given to a policy stays `f` alone
//! and does not reward the expert's *progress* (a value) in place of what the expert is paid.
//!
//! `f` may see the state alone (AIRL's state-only reward, [`DiscriminatorConfig::state_only`])
//! or the state and the action. On Pendulum-v1 the state-only one is what stays stable: a
//! state-action `f` also learns to tell the agent's exploration noise from the expert's
//! deterministic actions.
//!
//! [`RewardNet`] is `f`: a small tanh [`Mlp`] (f32, on the CPU, Glorot-initialized) on the
//! normalized `s` or `(s, a)`; the [`Discriminator`] steps it with the crate's [`Adam`] with
//! decoupled weight decay on the weights (AdamW). Its safetensors form
//! ([`RewardNet::to_bytes`]) is what the reward learner publishes and the SAC learner loads to
//! relabel every sampled batch ([`RewardNet::relabel`]).

use crate::batch::Batch;
use crate::nn::{flatten_grads, Activation, Adam, AdamConfig, Init, Linear, Mlp};
use crate::rng::Rng;
use crate::space::Space;
use candle_core::{DType, Device, Tensor};
use safetensors::tensor::TensorView;
use safetensors::Dtype;
use std::collections::HashMap;

/// The `format` metadata of a reward network's safetensors form.
pub const FORMAT: &str = "maxent-reward-v1";

/// Errors of this module.
#[derive(Debug, thiserror::Error)]
pub enum RewardError {
    #[error("reward network: {0}")]
    Invalid(String),
    /// A tensor operation failed (not expected on the CPU: shapes are checked before).
    #[error("reward network: tensor operation: {0}")]
    Tensor(#[from] candle_core::Error),
}

type Result<T> = std::result::Result<T, RewardError>;

fn invalid(s: impl Into<String>) -> RewardError {
    RewardError::Invalid(s.into())
}

/// How the discriminator is trained.
#[derive(Clone, Debug, PartialEq)]
pub struct DiscriminatorConfig {
    /// Hidden layer widths of `f`.
    pub hidden: Vec<usize>,
    /// Adam learning rate.
    pub lr: f64,
    /// Decoupled weight decay per step (as AdamW: `w -= lr · wd · w`).
    pub weight_decay: f64,
    /// The published reward is `f` clipped to `±reward_clip`.
    pub reward_clip: f32,
    /// `f(s)` instead of `f(s, a)`: AIRL's state-only reward. It cannot tell the agent's
    /// exploration noise from the expert's actions, only where each goes.
    pub state_only: bool,
    /// After every step, each weight matrix of `f` (and `h`) whose largest singular value is
    /// above this is scaled down to it (0: off). With tanh layers this bounds `f`'s Lipschitz
    /// constant in the normalized inputs by `bound^layers`, so the discriminator cannot draw
    /// an arbitrarily steep wall between expert and agent data: its logit, the reward, then
    /// grows smoothly with the distance from the expert's data instead of saturating at once.
    pub spectral_bound: f64,
    /// Weight λ of a gradient penalty on `f` (0: off): `λ · mean (‖∇ₓf(x̃)‖ − 1)²` at points
    /// `x̃` drawn uniformly on the segments between expert and agent inputs (WGAN-GP, as DAC
    /// uses it). Unlike [`DiscriminatorConfig::spectral_bound`], which caps the slope
    /// everywhere, it only asks for a unit slope between the two data sets, so the
    /// discriminator stays free to separate them while its logit rises at a bounded rate.
    pub grad_penalty: f64,
    /// DAC's absorbing state, with the learner's discount: `f` gets one more input, 1 for the
    /// absorbing state that every terminated episode enters and stays in (its other inputs
    /// 0), 0 elsewhere. The discriminator sees each terminated transition's absorbing state
    /// as one more sample of its side, and [`RewardNet::relabel`] gives a terminated
    /// transition the absorbing state's discounted value, `γ/(1 − γ)·f(absorbing)`, so that
    /// ending an episode costs what the expert's never ending earned (None: off, and a
    /// terminated episode just stops collecting reward).
    pub absorbing_gamma: Option<f64>,
}

/// AIRL's shaping potential `h(s)` with its optimizer (same learning rate and decay as `f`).
#[derive(Debug)]
struct Shaping {
    h: RewardNet,
    opt: Adam,
    gamma: f64,
}

impl Default for DiscriminatorConfig {
    fn default() -> Self {
        Self {
            hidden: vec![64, 64],
            lr: 3e-4,
            weight_decay: 1e-3,
            reward_clip: 10.0,
            state_only: false,
            spectral_bound: 0.0,
            grad_penalty: 0.0,
            absorbing_gamma: None,
        }
    }
}

/// The reward network `f(s, a)` (or `f(s)`): inputs normalized as `(x − offset) / scale`, tanh
/// hidden layers, one linear output.
#[derive(Debug)]
pub struct RewardNet {
    obs_dim: usize,
    act_dim: usize,
    /// Whether the action is an input (else `f(s)`; actions are still checked for shape).
    use_action: bool,
    offset: Vec<f32>,
    scale: Vec<f32>,
    /// `inp → hidden… → 1`, tanh, f32 on the CPU.
    mlp: Mlp,
    clip: f32,
    /// With an absorbing-state input ([`DiscriminatorConfig::absorbing_gamma`]): the discount
    /// its value is summed with.
    absorbing_gamma: Option<f64>,
}

/// A deep copy: Adam updates parameters in place, so a clone that shared storage would train
/// along with the original.
impl Clone for RewardNet {
    fn clone(&self) -> Self {
        Self {
            offset: self.offset.clone(),
            scale: self.scale.clone(),
            mlp: self.mlp.deep_clone().expect("copying CPU tensors"),
            ..*self
        }
    }
}

/// Equal dims, normalization, clip and parameter values.
impl PartialEq for RewardNet {
    fn eq(&self, other: &Self) -> bool {
        let values = |n: &Self| -> Option<Vec<(Vec<usize>, Vec<f32>)>> {
            n.mlp
                .params()
                .into_iter()
                .map(|t| Some((t.dims().to_vec(), host(t).ok()?)))
                .collect()
        };
        (self.obs_dim, self.act_dim, self.use_action, self.clip)
            == (other.obs_dim, other.act_dim, other.use_action, other.clip)
            && self.absorbing_gamma == other.absorbing_gamma
            && (&self.offset, &self.scale) == (&other.offset, &other.scale)
            && self.mlp.activation == other.mlp.activation
            && matches!((values(self), values(other)), (Some(a), Some(b)) if a == b)
    }
}

/// A tensor's values, flat.
fn host(t: &Tensor) -> Result<Vec<f32>> {
    Ok(t.flatten_all()?.to_vec1::<f32>()?)
}

/// Normalization of `(s, a)` for the network: the midpoint and half-width of each finite Box
/// bound, else the mean and standard deviation of `samples` (`n × dim`, may be empty: then 0
/// and 1).
pub fn normalization(space: &Space, samples: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let dim = space.flat_dim();
    let n = samples.len().checked_div(dim).unwrap_or(0);
    let mut offset = vec![0.0f32; dim];
    let mut scale = vec![1.0f32; dim];
    for d in 0..dim {
        let bounds = match space {
            Space::Box { low, high } if low[d].is_finite() && high[d].is_finite() => {
                Some((low[d], high[d]))
            }
            _ => None,
        };
        match bounds {
            Some((lo, hi)) if hi > lo => {
                offset[d] = 0.5 * (lo + hi);
                scale[d] = 0.5 * (hi - lo);
            }
            _ if n > 1 => {
                let col = (0..n).map(|i| samples[i * dim + d] as f64);
                let mean = col.clone().sum::<f64>() / n as f64;
                let var = col.map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
                offset[d] = mean as f32;
                scale[d] = var.sqrt().max(1e-3) as f32;
            }
            _ => {}
        }
    }
    (offset, scale)
}

impl RewardNet {
    /// A fresh network for `obs_dim + act_dim` inputs (`obs_dim` with
    /// [`DiscriminatorConfig::state_only`]) with the given normalization (`offset` and `scale`
    /// of the input length, scales positive).
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        offset: Vec<f32>,
        scale: Vec<f32>,
        cfg: &DiscriminatorConfig,
        rng: &mut Rng,
    ) -> Result<Self> {
        let inp = obs_dim + if cfg.state_only { 0 } else { act_dim };
        if offset.len() != inp || scale.len() != inp {
            return Err(invalid(format!(
                "normalization has {} offsets and {} scales for {inp} inputs",
                offset.len(),
                scale.len()
            )));
        }
        if scale.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(invalid("normalization scales must be finite and positive"));
        }
        if !(cfg.reward_clip.is_finite() && cfg.reward_clip > 0.0) {
            return Err(invalid("reward_clip must be finite and positive"));
        }
        if let Some(g) = cfg.absorbing_gamma {
            if !(0.0..1.0).contains(&g) {
                return Err(invalid(format!("absorbing-state γ {g} is not in [0, 1)")));
            }
        }
        let mut sizes = vec![inp + cfg.absorbing_gamma.is_some() as usize];
        sizes.extend(cfg.hidden.iter().copied().filter(|&h| h > 0));
        sizes.push(1);
        let mlp = Mlp::with_init(
            &sizes,
            Activation::Tanh,
            Init::GlorotUniform,
            DType::F32,
            rng,
            &Device::Cpu,
        )?;
        Ok(Self {
            obs_dim,
            act_dim,
            use_action: !cfg.state_only,
            offset,
            scale,
            mlp,
            clip: cfg.reward_clip,
            absorbing_gamma: cfg.absorbing_gamma,
        })
    }

    /// A fresh shaping potential `h(s)` for this reward: state-only, no action inputs, this
    /// network's observation normalization, `hidden` widths.
    pub fn potential(&self, hidden: &[usize], rng: &mut Rng) -> Result<Self> {
        let cfg = DiscriminatorConfig {
            hidden: hidden.to_vec(),
            reward_clip: self.clip,
            state_only: true,
            ..Default::default()
        };
        let od = self.obs_dim;
        RewardNet::new(
            od,
            0,
            self.offset[..od].to_vec(),
            self.scale[..od].to_vec(),
            &cfg,
            rng,
        )
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Whether `f` depends on the action (else it is `f(s)`).
    pub fn uses_action(&self) -> bool {
        self.use_action
    }

    /// The discount of the absorbing state's value, if `f` has an absorbing-state input.
    pub fn absorbing_gamma(&self) -> Option<f64> {
        self.absorbing_gamma
    }

    /// Inputs that are observation or action values (normalized by `offset` and `scale`).
    fn features(&self) -> usize {
        self.obs_dim + if self.use_action { self.act_dim } else { 0 }
    }

    /// The network's inputs: the features, and the absorbing-state flag if it has one.
    fn input_dim(&self) -> usize {
        self.features() + self.absorbing_gamma.is_some() as usize
    }

    /// `absorbing` more rows of normalized inputs for the absorbing state, appended to `x`:
    /// every feature 0 and the flag 1.
    fn push_absorbing(&self, x: &mut Vec<f32>, absorbing: usize) -> Result<()> {
        if absorbing > 0 && self.absorbing_gamma.is_none() {
            return Err(invalid(
                "absorbing-state samples for a reward without that input",
            ));
        }
        for _ in 0..absorbing {
            x.extend(std::iter::repeat_n(0.0, self.features()));
            x.push(1.0);
        }
        Ok(())
    }

    /// The reward of the absorbing state, clipped (None without that input).
    pub fn absorbing_reward(&self) -> Result<Option<f32>> {
        if self.absorbing_gamma.is_none() {
            return Ok(None);
        }
        let mut x = Vec::new();
        self.push_absorbing(&mut x, 1)?;
        let f = host(&self.mlp.forward(&self.input_tensor(x, 1)?)?)?[0];
        Ok(Some(f.clamp(-self.clip, self.clip)))
    }

    /// Scalar parameters in all.
    pub fn num_params(&self) -> usize {
        self.mlp.num_params()
    }

    fn inputs(&self, obs: &[f32], act: &[f32]) -> Result<(Vec<f32>, usize)> {
        let (od, ad) = (self.obs_dim, self.act_dim);
        let n = obs
            .len()
            .checked_div(od)
            .unwrap_or_else(|| act.len() / ad.max(1));
        if obs.len() != n * od || act.len() != n * ad {
            return Err(invalid(format!(
                "{} observation and {} action values do not make rows of {od} and {ad}",
                obs.len(),
                act.len()
            )));
        }
        let inp = self.input_dim();
        let mut x = Vec::with_capacity(n * inp);
        for r in 0..n {
            let start = x.len();
            x.extend_from_slice(&obs[r * od..(r + 1) * od]);
            if self.use_action {
                x.extend_from_slice(&act[r * ad..(r + 1) * ad]);
            }
            for ((v, o), s) in x[start..].iter_mut().zip(&self.offset).zip(&self.scale) {
                *v = (*v - o) / s;
            }
            if self.absorbing_gamma.is_some() {
                x.push(0.0);
            }
        }
        Ok((x, n))
    }

    /// The normalized inputs of [`RewardNet::inputs`] as an `(n, inputs)` tensor.
    fn input_tensor(&self, x: Vec<f32>, n: usize) -> Result<Tensor> {
        Ok(Tensor::from_vec(x, (n, self.input_dim()), &Device::Cpu)?)
    }

    /// `f(s, a)` for rows of observations (`n × obs_dim`) and actions (`n × act_dim`).
    pub fn f(&self, obs: &[f32], act: &[f32]) -> Result<Vec<f32>> {
        let (x, n) = self.inputs(obs, act)?;
        if n == 0 {
            return Ok(Vec::new());
        }
        host(&self.mlp.forward(&self.input_tensor(x, n)?)?)
    }

    /// The reward: `f(s, a)` clipped to `±reward_clip`.
    pub fn reward(&self, obs: &[f32], act: &[f32]) -> Result<Vec<f32>> {
        let c = self.clip;
        Ok(self
            .f(obs, act)?
            .into_iter()
            .map(|v| v.clamp(-c, c))
            .collect())
    }

    /// Replaces every reward of `batch` with this network's (the batch's own rewards are
    /// neither read nor kept). With an absorbing-state input, a terminated transition's
    /// reward also carries the absorbing state's value, `γ/(1 − γ)·r(absorbing)`: the SAC
    /// target stops bootstrapping there, so the value of staying in it forever is paid at once.
    pub fn relabel(&self, batch: &mut Batch) -> Result<()> {
        if batch.obs_dim != self.obs_dim || batch.act_dim != self.act_dim {
            return Err(invalid(format!(
                "a batch of ({}, {}) transitions for a reward of ({}, {})",
                batch.obs_dim, batch.act_dim, self.obs_dim, self.act_dim
            )));
        }
        batch.reward = self.reward(&batch.obs, &batch.action)?;
        if let (Some(g), Some(r)) = (self.absorbing_gamma, self.absorbing_reward()?) {
            let value = (g / (1.0 - g)) as f32 * r;
            for (rw, &t) in batch.reward.iter_mut().zip(&batch.terminated) {
                if t {
                    *rw += value;
                }
            }
        }
        Ok(())
    }

    /// Safetensors bytes: `offset`, `scale`, `layer{i}.w`/`.b`, and the metadata
    /// (`format`, dims, clip, plus `extra`).
    pub fn to_bytes(&self, extra: &HashMap<String, String>) -> Result<Vec<u8>> {
        let le = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let mut blobs: Vec<(String, Vec<usize>, Vec<u8>)> = vec![
            ("offset".into(), vec![self.offset.len()], le(&self.offset)),
            ("scale".into(), vec![self.scale.len()], le(&self.scale)),
        ];
        for (i, l) in self.mlp.layers.iter().enumerate() {
            let (inp, out) = (l.in_dim(), l.out_dim());
            blobs.push((
                format!("layer{i}.w"),
                vec![out, inp],
                le(&host(&l.torch_weight()?)?),
            ));
            blobs.push((format!("layer{i}.b"), vec![out], le(&host(&l.b)?)));
        }
        let views = blobs
            .iter()
            .map(|(k, shape, data)| {
                TensorView::new(Dtype::F32, shape.clone(), data)
                    .map(|v| (k.clone(), v))
                    .map_err(|e| invalid(e.to_string()))
            })
            .collect::<Result<Vec<_>>>()?;
        let mut meta = extra.clone();
        meta.insert("format".into(), FORMAT.into());
        meta.insert("obs_dim".into(), self.obs_dim.to_string());
        meta.insert("act_dim".into(), self.act_dim.to_string());
        meta.insert("layers".into(), self.mlp.layers.len().to_string());
        let inputs = if self.use_action {
            "state-action"
        } else {
            "state"
        };
        meta.insert("inputs".into(), inputs.into());
        meta.insert("reward_clip".into(), self.clip.to_string());
        if let Some(g) = self.absorbing_gamma {
            meta.insert("absorbing_gamma".into(), g.to_string());
        }
        safetensors::serialize(views, Some(meta)).map_err(|e| invalid(e.to_string()))
    }

    /// Reads [`RewardNet::to_bytes`], checking every shape; returns the metadata too.
    pub fn from_bytes(bytes: &[u8]) -> Result<(Self, HashMap<String, String>)> {
        let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| invalid(format!("not a safetensors file: {e}")))?;
        let meta = header.metadata().clone().unwrap_or_default();
        if meta.get("format").map(String::as_str) != Some(FORMAT) {
            return Err(invalid(format!(
                "format is {:?}, not {FORMAT:?}",
                meta.get("format")
            )));
        }
        let st =
            safetensors::SafeTensors::deserialize(bytes).map_err(|e| invalid(e.to_string()))?;
        let num = |k: &str| -> Result<usize> {
            meta.get(k)
                .and_then(|v| v.parse().ok())
                .ok_or_else(|| invalid(format!("metadata {k:?} missing or not a number")))
        };
        let (obs_dim, act_dim, nl) = (num("obs_dim")?, num("act_dim")?, num("layers")?);
        use crate::limits::{at_most, MAX_DIM, MAX_LAYERS};
        at_most("obs_dim", obs_dim, MAX_DIM).map_err(invalid)?;
        at_most("act_dim", act_dim, MAX_DIM).map_err(invalid)?;
        at_most("layers", nl, MAX_LAYERS).map_err(invalid)?;
        let clip: f32 = meta
            .get("reward_clip")
            .and_then(|v| v.parse().ok())
            .filter(|c: &f32| c.is_finite() && *c > 0.0)
            .ok_or_else(|| invalid("metadata \"reward_clip\" missing or invalid"))?;
        let get = |k: &str| -> Result<(Vec<usize>, Vec<f32>)> {
            let t = st
                .tensor(k)
                .map_err(|e| invalid(format!("tensor {k:?}: {e}")))?;
            if t.dtype() != Dtype::F32 {
                return Err(invalid(format!("tensor {k:?} is not f32")));
            }
            let v = t
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
                .collect::<Vec<f32>>();
            if v.iter().any(|x| !x.is_finite()) {
                return Err(invalid(format!("tensor {k:?} holds NaN or infinity")));
            }
            Ok((t.shape().to_vec(), v))
        };
        let use_action = match meta.get("inputs").map(String::as_str) {
            Some("state-action") => true,
            Some("state") => false,
            other => return Err(invalid(format!("metadata \"inputs\" is {other:?}"))),
        };
        let inp = obs_dim + if use_action { act_dim } else { 0 };
        let (so, offset) = get("offset")?;
        let (ss, scale) = get("scale")?;
        if so != [inp] || ss != [inp] || scale.iter().any(|s| *s <= 0.0) {
            return Err(invalid("offset/scale do not fit the input size"));
        }
        if nl == 0 {
            return Err(invalid("no layers"));
        }
        let absorbing_gamma = match meta.get("absorbing_gamma") {
            None => None,
            Some(v) => Some(
                v.parse::<f64>()
                    .ok()
                    .filter(|g| (0.0..1.0).contains(g))
                    .ok_or_else(|| invalid(format!("metadata \"absorbing_gamma\" is {v:?}")))?,
            ),
        };
        let mut layers = Vec::with_capacity(nl);
        let mut prev = inp + absorbing_gamma.is_some() as usize;
        for i in 0..nl {
            let (sw, w) = get(&format!("layer{i}.w"))?;
            let (sb, b) = get(&format!("layer{i}.b"))?;
            if sw.len() != 2 || sw[1] != prev || sb != [sw[0]] {
                return Err(invalid(format!("layer {i} has shapes {sw:?} and {sb:?}")));
            }
            let dev = &Device::Cpu;
            layers.push(Linear::from_torch(
                &Tensor::from_vec(w, (sw[0], prev), dev)?,
                &Tensor::from_vec(b, sw[0], dev)?,
            )?);
            prev = sw[0];
        }
        if prev != 1 {
            return Err(invalid(format!("the last layer has {prev} outputs, not 1")));
        }
        Ok((
            Self {
                obs_dim,
                act_dim,
                use_action,
                offset,
                scale,
                mlp: Mlp::from_layers(layers, Activation::Tanh)?,
                clip,
                absorbing_gamma,
            },
            meta,
        ))
    }
}

/// Transitions for one side of a discriminator step: `n × obs_dim` observations, `n × act_dim`
/// actions and, for the structured form, the current policy's `log π(a|s)` of each. The next
/// observations and `terminated` flags are read only with shaping (else they may be empty).
#[derive(Clone, Copy, Debug)]
pub struct Samples<'a> {
    pub obs: &'a [f32],
    pub act: &'a [f32],
    pub log_pi: Option<&'a [f32]>,
    pub next_obs: &'a [f32],
    pub terminated: &'a [bool],
    /// How many absorbing-state samples this side has besides its rows (for a reward with
    /// that input; their log π is taken as 0).
    pub absorbing: usize,
}

impl<'a> Samples<'a> {
    /// Samples without next observations (for a discriminator without shaping).
    pub fn new(obs: &'a [f32], act: &'a [f32], log_pi: Option<&'a [f32]>) -> Self {
        Self {
            obs,
            act,
            log_pi,
            next_obs: &[],
            terminated: &[],
            absorbing: 0,
        }
    }

    /// With `n` absorbing-state samples more.
    pub fn with_absorbing(self, n: usize) -> Self {
        Self {
            absorbing: n,
            ..self
        }
    }

    /// With the next observations and `terminated` flags that shaping needs.
    pub fn with_next(self, next_obs: &'a [f32], terminated: &'a [bool]) -> Self {
        Self {
            next_obs,
            terminated,
            ..self
        }
    }
}

/// What one discriminator step saw (before its update).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DiscStats {
    /// The logistic loss, averaged over the two classes.
    pub loss: f64,
    /// Fraction of expert transitions classified as expert (logit > 0).
    pub expert_acc: f64,
    /// Fraction of agent transitions classified as agent (logit < 0).
    pub agent_acc: f64,
    /// Mean `f` on expert transitions.
    pub expert_f: f64,
    /// Mean `f` on agent transitions.
    pub agent_f: f64,
    /// The gradient penalty's value (0 without one), not included in `loss`.
    pub grad_penalty: f64,
    /// Mean `‖∇ₓf‖` at the penalty's points (0 without a penalty).
    pub grad_norm: f64,
}

/// The discriminator: a [`RewardNet`] and its Adam state (AdamW: the weights decay, the biases
/// do not).
#[derive(Debug)]
pub struct Discriminator {
    pub net: RewardNet,
    opt: Adam,
    adam: AdamConfig,
    shaping: Option<Shaping>,
    spectral_bound: f64,
    grad_penalty: f64,
}

impl Clone for Discriminator {
    fn clone(&self) -> Self {
        Self {
            net: self.net.clone(),
            opt: self.opt.deep_clone().expect("copying CPU tensors"),
            adam: self.adam,
            shaping: self.shaping.as_ref().map(|s| Shaping {
                h: s.h.clone(),
                opt: s.opt.deep_clone().expect("copying CPU tensors"),
                gamma: s.gamma,
            }),
            spectral_bound: self.spectral_bound,
            grad_penalty: self.grad_penalty,
        }
    }
}

/// The largest singular value of the `rows × cols` row-major matrix `w`: power iteration on
/// `wᵀw` from a fixed start (deterministic), enough rounds for the small layers here.
fn spectral_norm(w: &[f32], rows: usize, cols: usize) -> f64 {
    let mut v = vec![1.0 / (cols as f64).sqrt(); cols];
    let mut sigma = 0.0;
    for _ in 0..50 {
        let u: Vec<f64> = (0..rows)
            .map(|r| (0..cols).map(|c| w[r * cols + c] as f64 * v[c]).sum())
            .collect();
        let mut next: Vec<f64> = (0..cols)
            .map(|c| (0..rows).map(|r| w[r * cols + c] as f64 * u[r]).sum())
            .collect();
        let norm = next.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm == 0.0 {
            return 0.0;
        }
        next.iter_mut().for_each(|x| *x /= norm);
        v = next;
        sigma = norm.sqrt(); // ‖wᵀw v‖ → σ² for the top singular vector v
    }
    sigma
}

/// Scales each weight matrix of `mlp` whose spectral norm is above `bound` down to `bound`.
fn bound_spectral_norms(mlp: &mut Mlp, bound: f64) -> Result<()> {
    for l in mlp.layers.iter_mut() {
        let (rows, cols) = (l.w.dims()[0], l.w.dims()[1]);
        let sigma = spectral_norm(&host(&l.w)?, rows, cols);
        if sigma > bound {
            l.w = (&l.w * (bound / sigma))?;
        }
    }
    Ok(())
}

fn softplus(x: f64) -> f64 {
    if x > 30.0 {
        x
    } else {
        x.exp().ln_1p()
    }
}

fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

impl Discriminator {
    pub fn new(net: RewardNet, cfg: DiscriminatorConfig) -> Self {
        let adam = AdamConfig {
            lr: cfg.lr,
            weight_decay: cfg.weight_decay,
            ..AdamConfig::default()
        };
        // Zeroed moments for CPU tensors: an allocation, nothing that can fail on input.
        let opt = Adam::with_decay_mask(adam, &net.mlp.params(), net.mlp.weight_mask())
            .expect("Adam state for CPU tensors");
        Self {
            net,
            opt,
            adam,
            shaping: None,
            spectral_bound: cfg.spectral_bound,
            grad_penalty: cfg.grad_penalty,
        }
    }

    /// Adds AIRL's shaping term `γ(1 − terminated)·h(s′) − h(s)` to the logit, with `h` the
    /// potential (a state-only network with no action inputs, as
    /// [`RewardNet::potential`] makes) and `gamma` the learner's discount. The reward stays
    /// `f`; `h` is trained along with it.
    pub fn with_shaping(mut self, h: RewardNet, gamma: f64) -> Result<Self> {
        if self.net.absorbing_gamma.is_some() {
            return Err(invalid(
                "shaping with an absorbing-state input is not supported",
            ));
        }
        if h.uses_action() || h.act_dim != 0 || h.obs_dim != self.net.obs_dim {
            return Err(invalid(format!(
                "a shaping potential must be h(s) of {} observation values, not ({}, {})",
                self.net.obs_dim, h.obs_dim, h.act_dim
            )));
        }
        if !(0.0..=1.0).contains(&gamma) {
            return Err(invalid(format!("shaping γ {gamma} is not in [0, 1]")));
        }
        let opt = Adam::with_decay_mask(self.adam, &h.mlp.params(), h.mlp.weight_mask())
            .expect("Adam state for CPU tensors");
        self.shaping = Some(Shaping { h, opt, gamma });
        Ok(self)
    }

    /// The shaping potential `h(s)`, if the logit has one.
    pub fn potential(&self) -> Option<&RewardNet> {
        self.shaping.as_ref().map(|s| &s.h)
    }

    /// Steps taken.
    pub fn updates(&self) -> u64 {
        self.opt.t
    }

    /// One Adam step on the logistic loss `½ mean_E softplus(−g) + ½ mean_A softplus(g)`,
    /// `g = f − log π` (or `g = f` without log π).
    pub fn step(&mut self, expert: Samples<'_>, agent: Samples<'_>) -> Result<DiscStats> {
        let (stats, grads, h_grads) = self.loss_and_grads(expert, agent)?;
        self.opt.step(self.net.mlp.params_mut(), &grads)?;
        if let (Some(sh), Some(g)) = (self.shaping.as_mut(), h_grads) {
            sh.opt.step(sh.h.mlp.params_mut(), &g)?;
        }
        if self.spectral_bound > 0.0 {
            bound_spectral_norms(&mut self.net.mlp, self.spectral_bound)?;
            if let Some(sh) = self.shaping.as_mut() {
                bound_spectral_norms(&mut sh.h.mlp, self.spectral_bound)?;
            }
        }
        Ok(stats)
    }

    /// `γ(1 − terminated)·h(s′) − h(s)` per row of `expert` then `agent` (empty without
    /// shaping), and what the backward pass of `h` needs.
    #[allow(clippy::type_complexity)]
    fn shaping_terms(
        &self,
        expert: &Samples<'_>,
        agent: &Samples<'_>,
    ) -> Result<Option<(Vec<f64>, Vec<f64>, crate::nn::MlpCache)>> {
        let Some(sh) = &self.shaping else {
            return Ok(None);
        };
        let od = self.net.obs_dim;
        let n = expert.obs.len() / od.max(1) + agent.obs.len() / od.max(1);
        for s in [expert, agent] {
            let rows = s.obs.len() / od.max(1);
            if s.next_obs.len() != s.obs.len() || s.terminated.len() != rows {
                return Err(invalid(format!(
                    "shaping needs the next observation and terminated flag of each of {rows} \
                     rows; got {} next values and {} flags",
                    s.next_obs.len(),
                    s.terminated.len()
                )));
            }
        }
        // Rows: s of expert and agent, then s′ of expert and agent.
        let mut obs = Vec::with_capacity(2 * n * od);
        obs.extend_from_slice(expert.obs);
        obs.extend_from_slice(agent.obs);
        obs.extend_from_slice(expert.next_obs);
        obs.extend_from_slice(agent.next_obs);
        let (x, rows) = sh.h.inputs(&obs, &[])?;
        let (out, cache) = sh.h.mlp.forward_cached(&sh.h.input_tensor(x, rows)?)?;
        let hv = host(&out)?;
        let discount: Vec<f64> = expert
            .terminated
            .iter()
            .chain(agent.terminated)
            .map(|&t| if t { 0.0 } else { sh.gamma })
            .collect();
        let term = (0..n)
            .map(|i| discount[i] * hv[n + i] as f64 - hv[i] as f64)
            .collect();
        Ok(Some((term, discount, cache)))
    }

    /// The statistics of the loss and its gradient, in the order of [`Mlp::params`], for `f`
    /// and (with shaping) for `h`.
    #[allow(clippy::type_complexity)]
    fn loss_and_grads(
        &self,
        expert: Samples<'_>,
        agent: Samples<'_>,
    ) -> Result<(DiscStats, Vec<Tensor>, Option<Vec<Tensor>>)> {
        let (mut xe, real_e) = self.net.inputs(expert.obs, expert.act)?;
        let (mut xa, real_a) = self.net.inputs(agent.obs, agent.act)?;
        if real_e == 0 || real_a == 0 {
            return Err(invalid(
                "a discriminator step needs expert and agent samples",
            ));
        }
        // The penalty's points lie between real inputs only: the absorbing state is a flag,
        // not a place on the continuum the penalty smooths, and tying its f to its neighbours
        // would keep it near the agent's (where dying costs no more than living).
        let penalty = if self.grad_penalty > 0.0 {
            let x = self.penalty_points(&xe, &xa, real_e, real_a);
            let x = self.net.input_tensor(x, real_e.max(real_a))?;
            Some(self.net.mlp.gradient_penalty(&x, self.grad_penalty, 1.0)?)
        } else {
            None
        };
        self.net.push_absorbing(&mut xe, expert.absorbing)?;
        self.net.push_absorbing(&mut xa, agent.absorbing)?;
        let (ne, na) = (real_e + expert.absorbing, real_a + agent.absorbing);
        // In the discounted occupancy a terminated episode stays in the absorbing state for
        // 1/(1 − γ) visits: each absorbing sample weighs that much in its side's mean.
        let w_abs = self.net.absorbing_gamma.map_or(1.0, |g| 1.0 / (1.0 - g));
        let weight = |i: usize, real: usize| if i < real { 1.0 } else { w_abs };
        let (we, wa) = (
            real_e as f64 + expert.absorbing as f64 * w_abs,
            real_a as f64 + agent.absorbing as f64 * w_abs,
        );
        for (s, n) in [(&expert, ne), (&agent, na)] {
            if let Some(lp) = s.log_pi {
                if lp.len() != n - s.absorbing {
                    return Err(invalid(format!("{} log π values for {n} rows", lp.len())));
                }
            }
        }
        let mut x = xe;
        x.extend_from_slice(&xa);
        let n = ne + na;
        let (out, cache) = self.net.mlp.forward_cached(&self.net.input_tensor(x, n)?)?;
        let f = host(&out)?;
        let shaping = self.shaping_terms(&expert, &agent)?;
        let lp =
            |s: &Samples<'_>, i: usize| s.log_pi.and_then(|l| l.get(i)).map_or(0.0, |&v| v as f64);
        let mut stats = DiscStats::default();
        // dL/dg per row (= dL/df).
        let mut delta = vec![0.0f32; n];
        for i in 0..n {
            let (is_expert, j) = if i < ne { (true, i) } else { (false, i - ne) };
            let g = f[i] as f64 + shaping.as_ref().map_or(0.0, |(t, _, _)| t[i])
                - if is_expert {
                    lp(&expert, j)
                } else {
                    lp(&agent, j)
                };
            if is_expert {
                let w = weight(j, real_e) / we;
                stats.loss += 0.5 * w * softplus(-g);
                stats.expert_acc += (g > 0.0) as u8 as f64 / ne as f64;
                stats.expert_f += f[i] as f64 / ne as f64;
                delta[i] = (0.5 * w * (sigmoid(g) - 1.0)) as f32;
            } else {
                let w = weight(j, real_a) / wa;
                stats.loss += 0.5 * w * softplus(g);
                stats.agent_acc += (g < 0.0) as u8 as f64 / na as f64;
                stats.agent_f += f[i] as f64 / na as f64;
                delta[i] = (0.5 * w * sigmoid(g)) as f32;
            }
        }
        let h_grads = match (&self.shaping, shaping) {
            (Some(sh), Some((_, discount, h_cache))) => {
                // dg/dh(s) = −1, dg/dh(s′) = γ(1 − terminated).
                let mut dh = vec![0.0f32; 2 * n];
                for i in 0..n {
                    dh[i] = -delta[i];
                    dh[n + i] = (discount[i] * delta[i] as f64) as f32;
                }
                let dh = Tensor::from_vec(dh, (2 * n, 1), &Device::Cpu)?;
                let (g, _) = sh.h.mlp.backward(&h_cache, &dh, true, false)?;
                Some(flatten_grads(g))
            }
            _ => None,
        };
        let delta = Tensor::from_vec(delta, (n, 1), &Device::Cpu)?;
        let (grads, _) = self.net.mlp.backward(&cache, &delta, true, false)?;
        let mut grads = flatten_grads(grads);
        if let Some((value, norm, gp)) = penalty {
            stats.grad_penalty = value;
            stats.grad_norm = norm;
            for (g, p) in grads.iter_mut().zip(&gp) {
                *g = (&*g + p)?;
            }
        }
        Ok((stats, grads, h_grads))
    }

    /// The gradient penalty's points, in normalized inputs: row `i` is `ε·e_i + (1 − ε)·a_j`
    /// with `j = i mod na` (the longer side's rows all used) and `ε ~ U(0, 1)` drawn from the
    /// step count, so a step is reproducible.
    fn penalty_points(&self, xe: &[f32], xa: &[f32], ne: usize, na: usize) -> Vec<f32> {
        let inp = self.net.input_dim();
        let rows = ne.max(na);
        let mut rng = Rng::seed(0x6770_u64 ^ self.opt.t.wrapping_mul(0x9e37_79b9_7f4a_7c15));
        let mut x = Vec::with_capacity(rows * inp);
        for i in 0..rows {
            let (e, a) = (&xe[(i % ne) * inp..][..inp], &xa[(i % na) * inp..][..inp]);
            let eps = rng.uniform() as f32;
            x.extend(e.iter().zip(a).map(|(e, a)| eps * e + (1.0 - eps) * a));
        }
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn net(rng: &mut Rng, hidden: Vec<usize>) -> RewardNet {
        let cfg = DiscriminatorConfig {
            hidden,
            ..Default::default()
        };
        RewardNet::new(2, 1, vec![0.0; 3], vec![1.0, 2.0, 0.5], &cfg, rng).unwrap()
    }

    /// The loss of [`Discriminator::step`] recomputed from `f` alone.
    fn loss(d: &Discriminator, e: Samples<'_>, a: Samples<'_>) -> f64 {
        let fe = d.net.f(e.obs, e.act).unwrap();
        let fa = d.net.f(a.obs, a.act).unwrap();
        let lp = |s: &Samples<'_>, i: usize| s.log_pi.map_or(0.0, |l| l[i] as f64);
        let le: f64 = fe
            .iter()
            .enumerate()
            .map(|(i, &f)| softplus(-(f as f64 - lp(&e, i))))
            .sum::<f64>()
            / fe.len() as f64;
        let la: f64 = fa
            .iter()
            .enumerate()
            .map(|(i, &f)| softplus(f as f64 - lp(&a, i)))
            .sum::<f64>()
            / fa.len() as f64;
        0.5 * (le + la)
    }

    #[test]
    fn backward_matches_finite_differences() {
        let mut rng = Rng::seed(3);
        let n = net(&mut rng, vec![5, 4]);
        let d = Discriminator::new(n, DiscriminatorConfig::default());
        let (eo, ea) = (rng.normal_vec_f32(8), rng.normal_vec_f32(4));
        let (ao, aa) = (rng.normal_vec_f32(6), rng.normal_vec_f32(3));
        let lpe = rng.normal_vec_f32(4);
        let lpa = rng.normal_vec_f32(3);
        let e = Samples::new(&eo, &ea, Some(&lpe));
        let a = Samples::new(&ao, &aa, Some(&lpa));
        // Analytic gradients, in the order of `Mlp::params` (w0, b0, w1, b1, …).
        let (_, grads, _) = d.loss_and_grads(e, a).unwrap();
        let h = 1e-3f32;
        let mut checked = 0;
        for (k, g) in grads.iter().enumerate() {
            let g = host(g).unwrap();
            let (li, what) = (k / 2, if k % 2 == 0 { "w" } else { "b" });
            // `d` with parameter tensor `k`, element `i`, moved by `dx`.
            let moved = |i: usize, dx: f32| {
                let mut c = d.clone();
                let p = &mut c.net.mlp.params_mut()[k];
                let mut v = host(p).unwrap();
                v[i] += dx;
                **p = Tensor::from_vec(v, p.dims(), &Device::Cpu).unwrap();
                c
            };
            for (i, &ana) in g.iter().enumerate() {
                let num = (loss(&moved(i, h), e, a) - loss(&moved(i, -h), e, a)) / (2.0 * h as f64);
                let ana = ana as f64;
                assert!(
                    (num - ana).abs() < 2e-3 * (1.0 + num.abs()),
                    "layer {li} {what} [{i}]: numeric {num} vs analytic {ana}"
                );
                checked += 1;
            }
        }
        assert_eq!(checked, d.net.num_params());
    }

    /// The loss with shaping, recomputed from `f` and `h` alone.
    fn shaped_loss(d: &Discriminator, e: Samples<'_>, a: Samples<'_>) -> f64 {
        let h = d.potential().unwrap();
        let gamma = d.shaping.as_ref().unwrap().gamma;
        let side = |s: &Samples<'_>, sign: f64| -> f64 {
            let f = d.net.f(s.obs, s.act).unwrap();
            let hs = h.f(s.obs, &[]).unwrap();
            let hn = h.f(s.next_obs, &[]).unwrap();
            let n = f.len();
            (0..n)
                .map(|i| {
                    let disc = if s.terminated[i] { 0.0 } else { gamma };
                    let lp = s.log_pi.map_or(0.0, |l| l[i] as f64);
                    let g = f[i] as f64 + disc * hn[i] as f64 - hs[i] as f64 - lp;
                    softplus(sign * g)
                })
                .sum::<f64>()
                / n as f64
        };
        0.5 * (side(&e, -1.0) + side(&a, 1.0))
    }

    /// With shaping, the gradients of `f` and of `h` both match finite differences of the
    /// logistic loss on `g = f(s) + γ(1 − terminated)h(s′) − h(s) − log π`.
    #[test]
    fn shaping_backward_matches_finite_differences() {
        let mut rng = Rng::seed(11);
        let cfg = DiscriminatorConfig {
            hidden: vec![4, 3],
            state_only: true,
            ..Default::default()
        };
        let f = RewardNet::new(2, 1, vec![0.1, 0.0], vec![1.0, 2.0], &cfg, &mut rng).unwrap();
        let h = f.potential(&[5], &mut rng).unwrap();
        let d = Discriminator::new(f, cfg.clone())
            .with_shaping(h, 0.9)
            .unwrap();
        let (eo, en, ea) = (
            rng.normal_vec_f32(8),
            rng.normal_vec_f32(8),
            rng.normal_vec_f32(4),
        );
        let (ao, an, aa) = (
            rng.normal_vec_f32(6),
            rng.normal_vec_f32(6),
            rng.normal_vec_f32(3),
        );
        let (lpe, lpa) = (rng.normal_vec_f32(4), rng.normal_vec_f32(3));
        let (te, ta) = ([false, true, false, false], [true, false, false]);
        let e = Samples::new(&eo, &ea, Some(&lpe)).with_next(&en, &te);
        let a = Samples::new(&ao, &aa, Some(&lpa)).with_next(&an, &ta);
        let (_, fg, hg) = d.loss_and_grads(e, a).unwrap();
        let hg = hg.expect("shaping gradients");
        let step = 1e-3f32;
        let mut checked = 0;
        for (of_h, grads) in [(false, &fg), (true, &hg)] {
            for (k, g) in grads.iter().enumerate() {
                let moved = |i: usize, dx: f32| {
                    let mut c = d.clone();
                    let mlp = if of_h {
                        &mut c.shaping.as_mut().unwrap().h.mlp
                    } else {
                        &mut c.net.mlp
                    };
                    let p = &mut mlp.params_mut()[k];
                    let mut v = host(p).unwrap();
                    v[i] += dx;
                    **p = Tensor::from_vec(v, p.dims(), &Device::Cpu).unwrap();
                    c
                };
                for (i, &ana) in host(g).unwrap().iter().enumerate() {
                    let num = (shaped_loss(&moved(i, step), e, a)
                        - shaped_loss(&moved(i, -step), e, a))
                        / (2.0 * step as f64);
                    assert!(
                        (num - ana as f64).abs() < 2e-3 * (1.0 + num.abs()),
                        "{} param {k} [{i}]: numeric {num} vs analytic {ana}",
                        if of_h { "h" } else { "f" }
                    );
                    checked += 1;
                }
            }
        }
        let h = d.potential().unwrap();
        assert_eq!(checked, d.net.num_params() + h.num_params());
        // A step moves both networks.
        let mut d2 = d.clone();
        d2.step(e, a).unwrap();
        assert_ne!(d2.net, d.net);
        assert_ne!(d2.potential().unwrap(), h);
        // Shaping needs s′ and the flags of every row, and an h(s) of the right size.
        assert!(d.loss_and_grads(Samples::new(&eo, &ea, None), a).is_err());
        let wrong = RewardNet::new(3, 0, vec![0.0; 3], vec![1.0; 3], &cfg, &mut rng).unwrap();
        let again = RewardNet::new(2, 1, vec![0.0; 2], vec![1.0; 2], &cfg, &mut rng).unwrap();
        assert!(Discriminator::new(again.clone(), cfg.clone())
            .with_shaping(wrong, 0.9)
            .is_err());
        let h2 = again.potential(&[2], &mut rng).unwrap();
        assert!(Discriminator::new(again, cfg)
            .with_shaping(h2, 1.5)
            .is_err());
    }

    /// Expert actions near +1, agent actions near −1, same states: the discriminator learns to
    /// tell them apart and `f` ranks expert-like actions higher.
    #[test]
    fn separates_expert_from_agent_and_rewards_the_expert() {
        let mut rng = Rng::seed(7);
        let mut d = Discriminator::new(
            net(&mut rng, vec![32, 32]),
            DiscriminatorConfig {
                lr: 3e-3,
                ..Default::default()
            },
        );
        let mut first = None;
        let mut last = DiscStats::default();
        for _ in 0..300 {
            let obs = rng.normal_vec_f32(2 * 64);
            let ea: Vec<f32> = (0..64).map(|_| 1.0 + 0.2 * rng.normal() as f32).collect();
            let aa: Vec<f32> = (0..64).map(|_| -1.0 + 0.2 * rng.normal() as f32).collect();
            let s = d
                .step(Samples::new(&obs, &ea, None), Samples::new(&obs, &aa, None))
                .unwrap();
            first.get_or_insert(s);
            last = s;
        }
        let first = first.unwrap();
        assert!(first.loss > 0.6 && last.loss < 0.1, "{first:?} → {last:?}");
        assert!(last.expert_acc > 0.95 && last.agent_acc > 0.95, "{last:?}");
        let obs = [0.3f32, -0.2, 0.3, -0.2];
        let r = d.net.reward(&obs, &[0.9, -0.9]).unwrap();
        assert!(r[0] > r[1] + 1.0, "{r:?}");
        assert_eq!(d.updates(), 300);
    }

    /// Trains on expert actions around +1 and agent actions around −1 (gradient penalty
    /// `penalty`; with `absorbing`, 8 absorbing samples a step on the agent's side only);
    /// returns the discriminator and its last step's statistics.
    fn train_separable(penalty: f64, absorbing: Option<f64>) -> (Discriminator, DiscStats) {
        let mut rng = Rng::seed(7);
        let cfg = DiscriminatorConfig {
            hidden: vec![32, 32],
            lr: 3e-3,
            grad_penalty: penalty,
            absorbing_gamma: absorbing,
            ..Default::default()
        };
        let n = RewardNet::new(2, 1, vec![0.0; 3], vec![1.0, 2.0, 0.5], &cfg, &mut rng).unwrap();
        let mut d = Discriminator::new(n, cfg);
        let mut last = DiscStats::default();
        for _ in 0..300 {
            let obs = rng.normal_vec_f32(2 * 64);
            let ea: Vec<f32> = (0..64).map(|_| 1.0 + 0.2 * rng.normal() as f32).collect();
            let aa: Vec<f32> = (0..64).map(|_| -1.0 + 0.2 * rng.normal() as f32).collect();
            // With an absorbing state: the agent's episodes end (8 of 64), the expert's never.
            let abs = if absorbing.is_some() { 8 } else { 0 };
            last = d
                .step(
                    Samples::new(&obs, &ea, None),
                    Samples::new(&obs, &aa, None).with_absorbing(abs),
                )
                .unwrap();
        }
        (d, last)
    }

    /// With absorbing samples (weighted 1/(1 − γ) each) and the gradient penalty, the
    /// gradient is that of the loss the step reports plus the penalty, by central differences.
    #[test]
    fn absorbing_weights_and_penalty_match_finite_differences() {
        let mut rng = Rng::seed(4);
        let cfg = DiscriminatorConfig {
            hidden: vec![5],
            absorbing_gamma: Some(0.8),
            grad_penalty: 2.0,
            ..Default::default()
        };
        let n = RewardNet::new(2, 1, vec![0.0; 3], vec![1.0; 3], &cfg, &mut rng).unwrap();
        let d = Discriminator::new(n, cfg);
        let (eo, ea) = (rng.normal_vec_f32(8), rng.normal_vec_f32(4));
        let (ao, aa) = (rng.normal_vec_f32(8), rng.normal_vec_f32(4));
        let e = Samples::new(&eo, &ea, None);
        let a = Samples::new(&ao, &aa, None).with_absorbing(2);
        let objective = |d: &Discriminator| {
            let (s, _, _) = d.loss_and_grads(e, a).unwrap();
            s.loss + s.grad_penalty
        };
        let (_, grads, _) = d.loss_and_grads(e, a).unwrap();
        let h = 1e-3f32;
        for (k, g) in grads.iter().enumerate() {
            for (i, &ana) in host(g).unwrap().iter().enumerate() {
                let moved = |dx: f32| {
                    let mut c = d.clone();
                    let p = &mut c.net.mlp.params_mut()[k];
                    let mut v = host(p).unwrap();
                    v[i] += dx;
                    **p = Tensor::from_vec(v, p.dims(), &Device::Cpu).unwrap();
                    objective(&c)
                };
                let num = (moved(h) - moved(-h)) / (2.0 * h as f64);
                assert!(
                    (num - ana as f64).abs() < 3e-3 * (1.0 + num.abs()),
                    "param {k} [{i}]: numeric {num} vs analytic {ana}"
                );
            }
        }
    }

    /// The gradient penalty holds the slope of `f` between the classes near 1 while the
    /// classes still separate, so `f` differs less between them than without it.
    #[test]
    fn gradient_penalty_bounds_the_slope_and_still_separates() {
        let centres = |d: &Discriminator| {
            let r = d.net.f(&[0.3, -0.2, 0.3, -0.2], &[1.0, -1.0]).unwrap();
            r[0] - r[1]
        };
        let (free, s_free) = train_separable(0.0, None);
        let (held, s_held) = train_separable(10.0, None);
        assert_eq!((s_free.grad_penalty, s_free.grad_norm), (0.0, 0.0));
        assert!(
            s_held.grad_norm > 0.5 && s_held.grad_norm < 1.5,
            "{s_held:?}"
        );
        assert!(
            s_held.expert_acc > 0.95 && s_held.agent_acc > 0.95,
            "{s_held:?}"
        );
        let (gap_free, gap_held) = (centres(&free), centres(&held));
        assert!(
            gap_held > 0.5 && gap_held < 0.6 * gap_free,
            "{gap_held} vs {gap_free}"
        );
    }

    /// With an absorbing state only the agent enters, its reward is learned negative, a
    /// terminated transition is paid γ/(1 − γ) of it on top of its own reward, and the input
    /// survives the safetensors round trip.
    #[test]
    fn absorbing_state_is_learned_and_paid_at_termination() {
        let (d, last) = train_separable(0.0, Some(0.9));
        assert!(last.agent_acc > 0.95, "{last:?}");
        let r_abs = d.net.absorbing_reward().unwrap().unwrap();
        assert!(r_abs < -1.0, "absorbing reward {r_abs}");
        let mut b = Batch::with_capacity(
            crate::batch::BatchSpec {
                obs_dim: 2,
                act_dim: 1,
            },
            2,
        );
        for terminated in [false, true] {
            b.push(&crate::batch::Transition {
                obs: vec![0.5, 0.5],
                action: vec![1.0],
                reward: 0.0,
                next_obs: vec![0.0, 0.0],
                terminated,
                truncated: false,
                actor_id: 0,
                episode_id: 0,
                policy_version: 0,
            });
        }
        d.net.relabel(&mut b).unwrap();
        let f = d.net.reward(&b.obs[..2], &b.action[..1]).unwrap()[0];
        assert_eq!(b.reward[0], f);
        assert!(
            (b.reward[1] - (f + 9.0 * r_abs)).abs() < 1e-4,
            "{:?}",
            b.reward
        );
        let (back, _) = RewardNet::from_bytes(&d.net.to_bytes(&HashMap::new()).unwrap()).unwrap();
        assert_eq!(back, d.net);
        assert_eq!(back.absorbing_gamma(), Some(0.9));
        // A reward without the input refuses absorbing samples.
        let (mut plain, _) = train_separable(0.0, None);
        let (o, a) = ([0.0f32, 0.0], [0.0f32]);
        assert!(plain
            .step(
                Samples::new(&o, &a, None),
                Samples::new(&o, &a, None).with_absorbing(1)
            )
            .is_err());
    }

    #[test]
    fn spectral_bound_holds_after_every_step() {
        assert!((spectral_norm(&[3.0, 0.0, 0.0, 1.0], 2, 2) - 3.0).abs() < 1e-9);
        // A rank-one matrix u vᵀ has σ = ‖u‖‖v‖.
        let (u, v) = ([1.0f32, 2.0, 2.0], [3.0f32, 4.0]);
        let w: Vec<f32> = u
            .iter()
            .flat_map(|a| v.iter().map(move |b| a * b))
            .collect();
        assert!((spectral_norm(&w, 3, 2) - 15.0).abs() < 1e-6);
        let mut rng = Rng::seed(9);
        let cfg = DiscriminatorConfig {
            hidden: vec![16, 16],
            lr: 0.05,
            spectral_bound: 0.5,
            ..Default::default()
        };
        let n = RewardNet::new(2, 1, vec![0.0; 3], vec![1.0; 3], &cfg, &mut rng).unwrap();
        let mut d = Discriminator::new(n, cfg);
        let (eo, ea) = (rng.normal_vec_f32(64), rng.normal_vec_f32(32));
        let ao: Vec<f32> = rng.normal_vec_f32(64).iter().map(|x| x + 3.0).collect();
        let aa = rng.normal_vec_f32(32);
        for _ in 0..50 {
            d.step(Samples::new(&eo, &ea, None), Samples::new(&ao, &aa, None))
                .unwrap();
            for l in &d.net.mlp.layers {
                let (r, c) = (l.w.dims()[0], l.w.dims()[1]);
                let sigma = spectral_norm(&host(&l.w).unwrap(), r, c);
                assert!(sigma <= 0.5 + 1e-4, "σ = {sigma}");
            }
        }
        // Bounded, it still learns which side is the expert's.
        let s = d
            .step(Samples::new(&eo, &ea, None), Samples::new(&ao, &aa, None))
            .unwrap();
        assert!(s.expert_f > s.agent_f, "{s:?}");
    }

    #[test]
    fn bytes_round_trip_and_bad_bytes_are_refused() {
        let mut rng = Rng::seed(1);
        let n = net(&mut rng, vec![8]);
        let mut extra = HashMap::new();
        extra.insert("version".to_string(), "17".to_string());
        let bytes = n.to_bytes(&extra).unwrap();
        let (back, meta) = RewardNet::from_bytes(&bytes).unwrap();
        assert_eq!(back, n);
        assert_eq!(meta["version"], "17");
        let obs = rng.normal_vec_f32(10);
        let act = rng.normal_vec_f32(5);
        assert_eq!(back.f(&obs, &act).unwrap(), n.f(&obs, &act).unwrap());
        assert!(RewardNet::from_bytes(b"nope").is_err());
        assert!(RewardNet::from_bytes(&bytes[..bytes.len() - 4]).is_err());
        // A policy-like safetensors file without the reward format is refused by name.
        let other = safetensors::serialize(
            vec![(
                "x",
                TensorView::new(Dtype::F32, vec![1], &[0u8; 4]).unwrap(),
            )],
            None,
        )
        .unwrap();
        let e = RewardNet::from_bytes(&other).unwrap_err().to_string();
        assert!(e.contains(FORMAT), "{e}");
        // Metadata declaring absurd sizes: refused before anything is allocated from them.
        for (k, v) in [
            ("layers", "1000000000000"),
            ("obs_dim", "99999999999"),
            ("act_dim", "99999999999"),
        ] {
            let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
            let mut meta = header.metadata().clone().unwrap();
            meta.insert(k.into(), v.into());
            let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
            let views: Vec<(String, TensorView<'_>)> = st.tensors();
            let crafted = safetensors::serialize(views, Some(meta)).unwrap();
            let e = RewardNet::from_bytes(&crafted).unwrap_err().to_string();
            assert!(e.contains(k) && e.contains("over the limit"), "{k}: {e}");
        }
    }

    /// The `maxent-reward-v1` layout, pinned by a file built by hand: `layer{i}.w` is
    /// `(out, in)` (PyTorch's), hidden layers tanh, inputs `((s, a) − offset) / scale`.
    #[test]
    fn reads_a_hand_built_v1_file() {
        let le = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let tensors = [
            ("offset", vec![2], le(&[0.0, 0.0])),
            ("scale", vec![2], le(&[1.0, 2.0])),
            ("layer0.w", vec![2, 2], le(&[1.0, 2.0, 3.0, 4.0])),
            ("layer0.b", vec![2], le(&[0.5, -0.5])),
            ("layer1.w", vec![1, 2], le(&[1.0, -1.0])),
            ("layer1.b", vec![1], le(&[0.25])),
        ];
        let views = tensors.iter().map(|(k, shape, data)| {
            (
                *k,
                TensorView::new(Dtype::F32, shape.clone(), data).unwrap(),
            )
        });
        let meta: HashMap<String, String> = [
            ("format", FORMAT),
            ("obs_dim", "1"),
            ("act_dim", "1"),
            ("layers", "2"),
            ("inputs", "state-action"),
            ("reward_clip", "10"),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
        let bytes = safetensors::serialize(views, Some(meta)).unwrap();
        let (n, _) = RewardNet::from_bytes(&bytes).unwrap();
        // x = (0.1, 0.4 / 2): z = (0.1 + 0.4 + 0.5, 0.3 + 0.8 − 0.5).
        let want = 1f32.tanh() - 0.6f32.tanh() + 0.25;
        let got = n.f(&[0.1], &[0.4]).unwrap();
        assert!((got[0] - want).abs() < 1e-6, "{got:?} vs {want}");
        assert_eq!(n.num_params(), 9);
        // Written back, every tensor is as it was, in the same layout.
        let back = n.to_bytes(&HashMap::new()).unwrap();
        let st = safetensors::SafeTensors::deserialize(&back).unwrap();
        for (k, shape, data) in &tensors {
            let t = st.tensor(k).unwrap();
            assert_eq!((t.shape(), t.data()), (&shape[..], &data[..]), "{k}");
        }
        assert_eq!(RewardNet::from_bytes(&back).unwrap().0, n);
    }

    #[test]
    fn relabel_replaces_every_reward_and_clips() {
        let mut rng = Rng::seed(2);
        let cfg = DiscriminatorConfig {
            hidden: vec![4],
            reward_clip: 0.01,
            ..Default::default()
        };
        let n = RewardNet::new(2, 1, vec![0.0; 3], vec![1.0; 3], &cfg, &mut rng).unwrap();
        let mut b = Batch::with_capacity(
            crate::batch::BatchSpec {
                obs_dim: 2,
                act_dim: 1,
            },
            3,
        );
        for i in 0..3 {
            b.push(&crate::batch::Transition {
                obs: vec![i as f32 * 10.0, 1.0],
                action: vec![-1.0],
                reward: 1e6,
                next_obs: vec![0.0, 0.0],
                terminated: false,
                truncated: false,
                actor_id: 0,
                episode_id: 0,
                policy_version: 0,
            });
        }
        n.relabel(&mut b).unwrap();
        assert_eq!(b.reward, n.reward(&b.obs, &b.action).unwrap());
        assert!(b.reward.iter().all(|r| r.abs() <= 0.01), "{:?}", b.reward);
        let mut wrong = Batch::with_capacity(
            crate::batch::BatchSpec {
                obs_dim: 3,
                act_dim: 1,
            },
            0,
        );
        assert!(n.relabel(&mut wrong).is_err());
    }

    /// A state-only reward ignores the action, round-trips, and still learns which states the
    /// expert visits.
    #[test]
    fn state_only_reward_ignores_actions() {
        let mut rng = Rng::seed(5);
        let cfg = DiscriminatorConfig {
            hidden: vec![16],
            lr: 3e-3,
            state_only: true,
            ..Default::default()
        };
        let n = RewardNet::new(2, 1, vec![0.0; 2], vec![1.0; 2], &cfg, &mut rng).unwrap();
        assert!(!n.uses_action());
        let obs = [0.5f32, -0.5, 0.5, -0.5];
        let r = n.reward(&obs, &[1.0, -1.0]).unwrap();
        assert_eq!(r[0], r[1]);
        let (back, _) = RewardNet::from_bytes(&n.to_bytes(&HashMap::new()).unwrap()).unwrap();
        assert_eq!(back, n);
        let mut d = Discriminator::new(n, cfg);
        for _ in 0..300 {
            let eo: Vec<f32> = (0..128).map(|_| 1.0 + 0.3 * rng.normal() as f32).collect();
            let ao: Vec<f32> = (0..128).map(|_| -1.0 + 0.3 * rng.normal() as f32).collect();
            let act = rng.normal_vec_f32(64);
            let e = Samples::new(&eo, &act, None);
            let a = Samples::new(&ao, &act, None);
            d.step(e, a).unwrap();
        }
        let r = d.net.reward(&[1.0, 1.0, -1.0, -1.0], &[0.0, 0.0]).unwrap();
        assert!(r[0] > r[1] + 1.0, "{r:?}");
        // The wrong action width is still refused.
        assert!(d.net.reward(&[1.0, 1.0], &[0.0, 0.0]).is_err());
    }

    #[test]
    fn normalization_uses_finite_bounds_else_the_samples() {
        let s = Space::Box {
            low: vec![-2.0, f32::NEG_INFINITY],
            high: vec![2.0, f32::INFINITY],
        };
        let (o, sc) = normalization(&s, &[0.0, 1.0, 1.0, 3.0]);
        assert_eq!(o, vec![0.0, 2.0]);
        assert_eq!(sc, vec![2.0, 1.0]);
        let (o, sc) = normalization(&s, &[]);
        assert_eq!((o, sc), (vec![0.0, 0.0], vec![2.0, 1.0]));
    }
}
