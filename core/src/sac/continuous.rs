//! SAC for box action spaces: twin Q critics with Polyak targets, a tanh-squashed Gaussian
//! policy, and α fixed or tuned toward −dim(A).
//!
//! One update, in the order Stable-Baselines3 runs it:
//!
//! 1. a ~ π(·|s) (reparameterised); α step on ∂J/∂log α = H − H̄.
//! 2. y = r + γ(1 − terminated)·(min_i Q_targ,i(s′, a′) − α·log π(a′|s′)), a′ ~ π(·|s′).
//! 3. Critics: ½·Σ_i mean (Q_i(s, a) − y)².
//! 4. Policy: mean(α·log π(a|s) − min_i Q_i(s, a)), through the just-updated critics.
//! 5. Q_targ ← (1 − τ)·Q_targ + τ·Q.
//!
//! With [`ContinuousSac::overlap`] (and `parallel`), steps 3 and 4 run at once on two threads:
//! step 4's gradient comes from the critics before step 3 changes them, as in implementations
//! that build every loss from one set of parameters before any optimizer steps (Stable-Baselines
//! 2's TensorFlow SAC, for one); then the critics step, and the policy.
//!
//! Networks work on actions scaled to [−1, 1]; the env's bounds are applied at the edges
//! ([`ContinuousSac::act`] and the batch actions in [`ContinuousSac::update`]).

use super::checkpoint::{adam_tensors, load_adam, load_mlp, mlp_tensors, parse_meta, MetaReader};
use super::squash::{self, SquashedSample};
use super::{
    host, join, step_critics, td_errors, update_targets, Result, SacConfig, SacError, Temperature,
    UpdateStats,
};
use crate::batch::Batch;
use crate::nn::{flatten_grads, Adam, Mlp};
use crate::rng::Rng;
use candle_core::{Device, Tensor};
use std::collections::HashMap;

mod autograd;

/// What steps 1–2 of an update leave for the rest: the sample a ~ π(·|s), the batch entropy,
/// the α of this update's losses and its loss, α before its step (restored if a later stage
/// skips), and the soft target y.
struct Sampled {
    pi: SquashedSample,
    entropy: f64,
    alpha: f64,
    alpha_loss: f64,
    before: Temperature,
    y: Vec<f32>,
}

/// The continuous-action agent.
#[derive(Debug)]
pub struct ContinuousSac {
    pub cfg: SacConfig,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub low: Vec<f32>,
    pub high: Vec<f32>,
    pub device: Device,
    /// obs → hidden → 2·A outputs: μ in columns 0..A, raw log σ in A..2A.
    pub actor: Mlp,
    /// (obs, a) → 1, twice.
    pub q: [Mlp; 2],
    pub q_target: [Mlp; 2],
    pub actor_opt: Adam,
    pub q_opt: [Adam; 2],
    pub temperature: Temperature,
    pub updates: u64,
    /// Per transition of the last completed update: |δ| = ½(|Q0 − y| + |Q1 − y|) at the
    /// critics before their step, the priority prioritized replay gives it back.
    pub td_errors: Vec<f32>,
    /// Run the update's independent work on two threads: the twin critics, and the forward
    /// passes before their step (bit-identical results). Off in a new agent; `train`, `up`
    /// and `learner` turn it on where the process may use two CPUs (`--parallel-critics`).
    pub parallel: bool,
    /// With `parallel`: compute the policy's gradient beside the critics' gradients, both from
    /// the critics as they were before this update's step, then step all three. Off, the
    /// policy's gradient comes from the critics after their step (as in SB3); on, it comes
    /// from the critics the critics' own losses were computed with, as when all of SAC's losses
    /// are built from one set of parameters and stepped together. The results differ from the
    /// sequential update; the work is the same, with no phase left to one thread.
    pub overlap: bool,
}

impl ContinuousSac {
    pub fn new(
        cfg: SacConfig,
        obs_dim: usize,
        low: Vec<f32>,
        high: Vec<f32>,
        rng: &mut Rng,
        device: &Device,
    ) -> Result<Self> {
        let act_dim = low.len();
        if act_dim == 0 || high.len() != act_dim {
            return Err(SacError::Config(
                "action box needs matching, non-empty bounds".into(),
            ));
        }
        if low
            .iter()
            .zip(&high)
            .any(|(l, h)| !(l.is_finite() && h.is_finite() && l < h))
        {
            return Err(SacError::Config(
                "SAC needs finite action bounds with low < high".into(),
            ));
        }
        let sizes = |inp: usize, out: usize| -> Vec<usize> {
            std::iter::once(inp)
                .chain(cfg.hidden.iter().copied())
                .chain(std::iter::once(out))
                .collect()
        };
        let actor = Mlp::new(&sizes(obs_dim, 2 * act_dim), rng, device)?;
        let q = [
            Mlp::new(&sizes(obs_dim + act_dim, 1), rng, device)?,
            Mlp::new(&sizes(obs_dim + act_dim, 1), rng, device)?,
        ];
        let q_target = [q[0].deep_clone()?, q[1].deep_clone()?];
        let adam = cfg.adam();
        let actor_opt = Adam::new(adam, &actor.params())?;
        let q_opt = [
            Adam::new(adam, &q[0].params())?,
            Adam::new(adam, &q[1].params())?,
        ];
        let target_entropy = cfg.target_entropy.unwrap_or(-(act_dim as f64));
        Ok(Self {
            temperature: Temperature::new(cfg.ent_coef, target_entropy),
            cfg,
            obs_dim,
            act_dim,
            low,
            high,
            device: device.clone(),
            actor,
            q,
            q_target,
            actor_opt,
            q_opt,
            updates: 0,
            td_errors: Vec::new(),
            parallel: false,
            overlap: false,
        })
    }

    /// Env-space action from a [−1, 1] action, dimension `j`.
    fn unscale(&self, a: f32, j: usize) -> f32 {
        self.low[j] + 0.5 * (a + 1.0) * (self.high[j] - self.low[j])
    }

    /// [−1, 1] action from an env-space action, dimension `j`.
    fn scale(&self, a: f32, j: usize) -> f32 {
        (2.0 * (a - self.low[j]) / (self.high[j] - self.low[j]) - 1.0).clamp(-1.0, 1.0)
    }

    fn sample_head(&self, head: &[f32], rng: &mut Rng) -> SquashedSample {
        let n = head.len() / (2 * self.act_dim);
        let eps = rng.normal_vec_f32(n * self.act_dim);
        squash::sample(
            head,
            self.act_dim,
            (self.cfg.log_std_min, self.cfg.log_std_max),
            eps,
        )
    }

    /// Actions in env space for `obs` (`n × obs_dim`): tanh(μ) when deterministic, else a sample.
    pub fn act(&self, obs: &[f32], deterministic: bool, rng: &mut Rng) -> Result<Vec<f32>> {
        let n = obs.len() / self.obs_dim;
        let x = Tensor::from_slice(obs, (n, self.obs_dim), &self.device)?;
        let head = host(&self.actor.forward(&x)?)?;
        let a = if deterministic {
            squash::deterministic(&head, self.act_dim)
        } else {
            self.sample_head(&head, rng).action
        };
        Ok(a.iter()
            .enumerate()
            .map(|(k, &v)| self.unscale(v, k % self.act_dim))
            .collect())
    }

    /// [`ContinuousSac::act`] together with log π(a|s) per row (length `n`) of the actions
    /// returned: the same draws from `rng` and the same actions as `act`. The log-probability
    /// is the one SAC's losses use, of the tanh-squashed action in [−1, 1] (Gaussian density of
    /// u minus log(1 − tanh² u), in the stable form), no term for the affine map to the env's
    /// bounds. Deterministic: the density at the mode, u = μ (ε = 0).
    pub fn act_with_log_prob(
        &self,
        obs: &[f32],
        deterministic: bool,
        rng: &mut Rng,
    ) -> Result<(Vec<f32>, Vec<f32>)> {
        let n = obs.len() / self.obs_dim;
        let x = Tensor::from_slice(obs, (n, self.obs_dim), &self.device)?;
        let head = host(&self.actor.forward(&x)?)?;
        let s = if deterministic {
            squash::sample(
                &head,
                self.act_dim,
                (self.cfg.log_std_min, self.cfg.log_std_max),
                vec![0.0; n * self.act_dim],
            )
        } else {
            self.sample_head(&head, rng)
        };
        let a = s
            .action
            .iter()
            .enumerate()
            .map(|(k, &v)| self.unscale(v, k % self.act_dim))
            .collect();
        Ok((a, s.log_prob))
    }

    /// log π(a|s) per row of given env-space actions `act` (`n × act_dim`) for `obs`, in the
    /// convention of [`ContinuousSac::act_with_log_prob`] (the density of the squashed action
    /// in [−1, 1]). Actions on the bounds are moved in by 1e-6 (tanh never reaches ±1), so the
    /// density there is large but finite.
    pub fn log_prob(&self, obs: &[f32], act: &[f32]) -> Result<Vec<f32>> {
        let n = obs.len() / self.obs_dim;
        if obs.len() != n * self.obs_dim || act.len() != n * self.act_dim {
            return Err(SacError::Config(format!(
                "log_prob: {} observation and {} action values for dims {} and {}",
                obs.len(),
                act.len(),
                self.obs_dim,
                self.act_dim
            )));
        }
        let x = Tensor::from_slice(obs, (n, self.obs_dim), &self.device)?;
        let head = host(&self.actor.forward(&x)?)?;
        let ad = self.act_dim;
        let (lo, hi) = (self.cfg.log_std_min, self.cfg.log_std_max);
        Ok((0..n)
            .map(|i| {
                let row = &head[i * 2 * ad..(i + 1) * 2 * ad];
                (0..ad)
                    .map(|j| {
                        let y =
                            (self.scale(act[i * ad + j], j) as f64).clamp(-1.0 + 1e-6, 1.0 - 1e-6);
                        let u = y.atanh();
                        let ls = row[ad + j].clamp(lo, hi) as f64;
                        let e = (u - row[j] as f64) / ls.exp();
                        squash::log_prob_dim(e, ls, u)
                    })
                    .sum::<f64>() as f32
            })
            .collect())
    }

    /// Actions in env space for `obs` (`n × obs_dim`) with the policy's Gaussian noise scaled:
    /// u = μ + scale·σ·ε, a = tanh(u), i.e. σ multiplied by `scale` (after the log σ clamp).
    /// `scale` 1 is exactly [`ContinuousSac::act`]'s sample (the same draws from `rng`), 0 the
    /// deterministic tanh(μ) (no draws), larger values explore more widely. Used by actors'
    /// exploration arms; `scale` must be finite and ≥ 0.
    pub fn act_scaled(&self, obs: &[f32], scale: f64, rng: &mut Rng) -> Result<Vec<f32>> {
        if !(scale.is_finite() && scale >= 0.0) {
            return Err(SacError::Config(format!(
                "noise scale {scale} must be finite and >= 0"
            )));
        }
        if scale == 0.0 {
            return self.act(obs, true, rng);
        }
        let n = obs.len() / self.obs_dim;
        let x = Tensor::from_slice(obs, (n, self.obs_dim), &self.device)?;
        let head = host(&self.actor.forward(&x)?)?;
        // σ·(scale·ε) = (scale·σ)·ε: scaling the standard normal draws scales σ. Only the action
        // of the sample is used (its log-probability is that of the unscaled policy).
        let eps: Vec<f32> = rng
            .normal_vec_f32(n * self.act_dim)
            .into_iter()
            .map(|e| (e as f64 * scale) as f32)
            .collect();
        let a = squash::sample(
            &head,
            self.act_dim,
            (self.cfg.log_std_min, self.cfg.log_std_max),
            eps,
        )
        .action;
        Ok(a.iter()
            .enumerate()
            .map(|(k, &v)| self.unscale(v, k % self.act_dim))
            .collect())
    }

    /// Actions in env space for `obs` (`n × obs_dim`) from given standard-normal draws `eps`
    /// (`n × act_dim`): u = μ + σ·ε, a = tanh(u). [`ContinuousSac::act`]'s sample is this
    /// with white ε from the rng; colored exploration noise passes correlated ε
    /// (`explore::colored`).
    pub fn act_with_noise(&self, obs: &[f32], eps: &[f32]) -> Result<Vec<f32>> {
        let n = obs.len() / self.obs_dim;
        if obs.len() != n * self.obs_dim || eps.len() != n * self.act_dim {
            return Err(SacError::Config(format!(
                "act_with_noise: {} observation and {} noise values for dims {} and {}",
                obs.len(),
                eps.len(),
                self.obs_dim,
                self.act_dim
            )));
        }
        let x = Tensor::from_slice(obs, (n, self.obs_dim), &self.device)?;
        let head = host(&self.actor.forward(&x)?)?;
        let a = squash::sample(
            &head,
            self.act_dim,
            (self.cfg.log_std_min, self.cfg.log_std_max),
            eps.to_vec(),
        )
        .action;
        Ok(a.iter()
            .enumerate()
            .map(|(k, &v)| self.unscale(v, k % self.act_dim))
            .collect())
    }

    fn critic_input(&self, obs: &Tensor, act: &[f32], n: usize) -> Result<Tensor> {
        let a = Tensor::from_slice(act, (n, self.act_dim), &self.device)?;
        Ok(Tensor::cat(&[obs, &a], 1)?)
    }

    /// The batch's observations and next observations as tensors and its actions scaled to
    /// [−1, 1]; `None` when something in it is not finite (the update is skipped before it
    /// changes a weight). A batch of other dimensions is an error.
    fn batch_inputs(&self, batch: &Batch) -> Result<Option<(Tensor, Tensor, Vec<f32>)>> {
        let n = batch.len();
        let (od, ad) = (self.obs_dim, self.act_dim);
        if n == 0 || batch.obs_dim != od || batch.act_dim != ad {
            return Err(SacError::Config(format!(
                "batch of {n} with dims ({}, {}) for an agent with ({od}, {ad})",
                batch.obs_dim, batch.act_dim
            )));
        }
        if batch.validate().is_err() {
            return Ok(None);
        }
        let dev = &self.device;
        let obs = Tensor::from_slice(&batch.obs, (n, od), dev)?;
        let next_obs = Tensor::from_slice(&batch.next_obs, (n, od), dev)?;
        let act: Vec<f32> = batch
            .action
            .iter()
            .enumerate()
            .map(|(k, &a)| self.scale(a, k % ad))
            .collect();
        Ok(Some((obs, next_obs, act)))
    }

    /// Step 2 of the update: y = r + γ(1 − terminated)·(min_i Q_targ,i(s′, a′) − α·log π(a′|s′))
    /// with a′ ~ π(·|s′), no gradients.
    fn soft_target(
        &self,
        batch: &Batch,
        next_obs: &Tensor,
        next_head: &[f32],
        alpha: f64,
        rng: &mut Rng,
    ) -> Result<Vec<f32>> {
        let n = batch.len();
        let next_pi = self.sample_head(next_head, rng);
        let x_next = self.critic_input(next_obs, &next_pi.action, n)?;
        let [t0, t1] = &self.q_target;
        let (qt0, qt1) = join(
            self.parallel,
            || host(&t0.forward(&x_next)?),
            || host(&t1.forward(&x_next)?),
        );
        let (qt0, qt1) = (qt0?, qt1?);
        let gamma = self.cfg.gamma as f32;
        Ok((0..n)
            .map(|i| {
                let soft_v = qt0[i].min(qt1[i]) - alpha as f32 * next_pi.log_prob[i];
                let not_done = if batch.terminated[i] { 0.0 } else { 1.0 };
                batch.reward[i] + gamma * not_done * soft_v
            })
            .collect())
    }

    /// One SAC update on `batch` (see the module doc for the steps).
    pub fn update(&mut self, batch: &Batch, rng: &mut Rng) -> Result<UpdateStats> {
        let n = batch.len();
        let Some((obs, next_obs, act)) = self.batch_inputs(batch)? else {
            return Ok(UpdateStats::skipped("batch", self.temperature.alpha()));
        };

        // 1–2. a ~ π(·|s), kept for the policy step; α; the soft target. The actor's forward
        // passes on s and s′ run on two threads with `parallel` (no draws in them: the draws
        // below keep their order, and the results are the same either way).
        let ((head, actor_cache), next_head) = self.actor_forwards(&obs, &next_obs)?;
        let p = match self.sample_and_target(&head, batch, &next_obs, &next_head, rng)? {
            Ok(p) => p,
            Err(skipped) => return Ok(skipped),
        };
        let (y, alpha) = (&p.y, p.alpha);

        // 3. Critics: ∂/∂Q_i of ½·mean (Q_i − y)² is (Q_i − y)/B; with importance weights w
        // (prioritized replay) the loss is ½·mean w·(Q_i − y)² and the gradient w·(Q_i − y)/B.
        // Both gradients are computed before either critic steps, so a non-finite loss leaves
        // both as they were.
        let x = self.critic_input(&obs, &act, n)?;
        let w = &batch.weights;
        let critic_grads = |q: &Mlp| -> Result<(f64, Vec<Tensor>, Vec<f32>)> {
            let (qk, cache) = q.forward_cached(&x)?;
            let qk = host(&qk)?;
            let (dq, loss): (Vec<f32>, f64) = if w.is_empty() {
                let dq = qk.iter().zip(y).map(|(q, y)| (q - y) / n as f32).collect();
                let sq = qk.iter().zip(y).map(|(q, y)| ((q - y) as f64).powi(2));
                (dq, 0.5 * sq.sum::<f64>() / n as f64)
            } else {
                let dq = (0..n).map(|i| w[i] * (qk[i] - y[i]) / n as f32).collect();
                let sq = (0..n).map(|i| w[i] as f64 * ((qk[i] - y[i]) as f64).powi(2));
                (dq, 0.5 * sq.sum::<f64>() / n as f64)
            };
            let dq = Tensor::from_vec(dq, (n, 1), &self.device)?;
            let (grads, _) = q.backward(&cache, &dq, true, false)?;
            Ok((loss, flatten_grads(grads), qk))
        };
        let [q0, q1] = &self.q;
        // With the overlap, step 4's gradient is taken beside step 3's, from the critics before
        // their step (the two sides' own joins let a thread that finishes first take work from
        // the other); without it, below, after their step.
        let ((r0, r1), early) = if self.parallel && self.overlap {
            let (critics, pol) = join(
                true,
                || join(true, || critic_grads(q0), || critic_grads(q1)),
                || self.policy_grads(&obs, &actor_cache, &p.pi, alpha),
            );
            (critics, Some(pol?))
        } else {
            let critics = join(self.parallel, || critic_grads(q0), || critic_grads(q1));
            (critics, None)
        };
        let ((l0, g0, qv0), (l1, g1, qv1)) = (r0?, r1?);
        let critic_loss = l0 + l1;
        if !critic_loss.is_finite() {
            return Ok(self.skip(p, "critic loss"));
        }
        step_critics(&mut self.q, &mut self.q_opt, [&g0, &g1], self.parallel)?;

        // 4. Policy: the critic term's gradient reaches a through whichever Q is smaller. (Its
        // inputs were checked above, so a non-finite loss here means the critics' outputs
        // overflowed: the critics have stepped, the policy and the targets do not.)
        let (grads, actor_loss) = match early {
            Some(pol) => pol,
            None => self.policy_grads(&obs, &actor_cache, &p.pi, alpha)?,
        };
        if !actor_loss.is_finite() {
            return Ok(self.skip(p, "policy loss"));
        }
        self.actor_opt.step(self.actor.params_mut(), &grads)?;

        // 5. Targets.
        self.finish(p, [&qv0, &qv1], critic_loss, actor_loss)
    }

    /// Steps 1–2 of both updates, from the actor's output `head` on the batch: a ~ π(·|s),
    /// α's step on its entropy, and the soft target y. `Err` is the skipped update (with α as
    /// it was) when the entropy or a target is not finite.
    fn sample_and_target(
        &mut self,
        head: &Tensor,
        batch: &Batch,
        next_obs: &Tensor,
        next_head: &[f32],
        rng: &mut Rng,
    ) -> Result<std::result::Result<Sampled, UpdateStats>> {
        let pi = self.sample_head(&host(head)?, rng);
        let entropy = -mean(&pi.log_prob);
        if !entropy.is_finite() {
            return Ok(Err(UpdateStats::skipped(
                "entropy",
                self.temperature.alpha(),
            )));
        }
        let before = self.temperature.clone();
        let alpha_loss = self.temperature.loss(entropy);
        let alpha = self.temperature.step(&self.cfg.adam(), entropy);
        let y = self.soft_target(batch, next_obs, next_head, alpha, rng)?;
        let p = Sampled {
            pi,
            entropy,
            alpha,
            alpha_loss,
            before,
            y,
        };
        if p.y.iter().any(|v| !v.is_finite()) {
            return Ok(Err(self.skip(p, "target")));
        }
        Ok(Ok(p))
    }

    /// The actor's output on `obs` with its cache (for the policy's backward pass), and on
    /// `next_obs` on the host (for the soft target): on two threads with `parallel`.
    fn actor_forwards(
        &self,
        obs: &Tensor,
        next_obs: &Tensor,
    ) -> Result<((Tensor, crate::nn::MlpCache), Vec<f32>)> {
        let actor = &self.actor;
        let (now, next) = join(
            self.parallel,
            || actor.forward_cached(obs),
            || host(&actor.forward(next_obs)?),
        );
        Ok((now?, next?))
    }

    /// A skipped update after α stepped: α goes back to what it was.
    fn skip(&mut self, p: Sampled, stage: &'static str) -> UpdateStats {
        self.temperature = p.before;
        UpdateStats::skipped(stage, p.alpha)
    }

    /// Step 5 of both updates and their stats: the |TD errors| for prioritized replay (from
    /// the critics' values `q` before their step), the count, and the Polyak step.
    fn finish(
        &mut self,
        p: Sampled,
        q: [&[f32]; 2],
        critic_loss: f64,
        actor_loss: f64,
    ) -> Result<UpdateStats> {
        td_errors(q[0], q[1], &p.y, &mut self.td_errors);
        self.updates += 1;
        update_targets(&mut self.q_target, &self.q, self.updates, &self.cfg)?;
        let sum = |v: &[f32]| v.iter().map(|&x| x as f64).sum::<f64>();
        Ok(UpdateStats {
            critic_loss,
            actor_loss,
            alpha: p.alpha,
            alpha_loss: p.alpha_loss,
            entropy: p.entropy,
            q_mean: (sum(q[0]) + sum(q[1])) / (2 * p.y.len()) as f64,
            skipped: None,
        })
    }

    /// The gradient of the policy loss `mean_i(α·log π(a_i|s_i) − min_k Q_k(s_i, a_i))` with
    /// respect to the actor's parameters (in the order of its params), and the loss, for the
    /// reparameterised sample `pi` of the actor's output on `obs` (`actor_cache`): the critics'
    /// input gradients in the action slice, routed through whichever Q is smaller, then the
    /// squashed-Gaussian head and the actor's backward.
    fn policy_grads(
        &self,
        obs: &Tensor,
        actor_cache: &crate::nn::MlpCache,
        pi: &squash::SquashedSample,
        alpha: f64,
    ) -> Result<(Vec<Tensor>, f64)> {
        let n = pi.log_prob.len();
        let (od, ad) = (self.obs_dim, self.act_dim);
        let dev = &self.device;
        let x_pi = self.critic_input(obs, &pi.action, n)?;
        let [q0, q1] = &self.q;
        let fwd = |q: &Mlp| -> Result<(Vec<f32>, crate::nn::MlpCache)> {
            let (v, c) = q.forward_cached(&x_pi)?;
            Ok((host(&v)?, c))
        };
        let (r0, r1) = join(self.parallel, || fwd(q0), || fwd(q1));
        let ((qp0, c0), (qp1, c1)) = (r0?, r1?);
        let inv_n = 1.0 / n as f32;
        let mut d0 = vec![0f32; n];
        let mut d1 = vec![0f32; n];
        let mut actor_loss = 0.0f64;
        for i in 0..n {
            let q_min = if qp0[i] <= qp1[i] {
                d0[i] = -inv_n;
                qp0[i]
            } else {
                d1[i] = -inv_n;
                qp1[i]
            };
            actor_loss += (alpha * pi.log_prob[i] as f64 - q_min as f64) / n as f64;
        }
        let input_grad = |q: &Mlp, cache: &crate::nn::MlpCache, d: Vec<f32>| -> Result<Vec<f32>> {
            let d = Tensor::from_vec(d, (n, 1), &self.device)?;
            let (_, dx) = q.backward(cache, &d, false, true)?;
            host(&dx.expect("input gradient requested"))
        };
        let (g0, g1) = join(
            self.parallel,
            || input_grad(q0, &c0, d0),
            || input_grad(q1, &c1, d1),
        );
        let (g0, g1) = (g0?, g1?);
        let mut dl_da = vec![0f32; n * ad];
        for i in 0..n {
            for j in 0..ad {
                let k = i * (od + ad) + od + j;
                dl_da[i * ad + j] = g0[k] + g1[k];
            }
        }
        let dhead = squash::policy_loss_head_grad(pi, &dl_da, alpha, ad);
        let dhead = Tensor::from_vec(dhead, (n, 2 * ad), dev)?;
        let (grads, _) = self.actor.backward(actor_cache, &dhead, true, false)?;
        Ok((flatten_grads(grads), actor_loss))
    }

    /// Checkpoint tensors: `actor.*`, `q0.*`, `q1.*`, `q0_target.*`, `q1_target.*`, and Adam
    /// moments `adam.{actor,q0,q1}.{m,v}.*` (see `checkpoint` for the layout).
    pub fn named_tensors(&self) -> Result<Vec<(String, Tensor)>> {
        let mut out = mlp_tensors("actor", &self.actor)?;
        for k in 0..2 {
            out.extend(mlp_tensors(&format!("q{k}"), &self.q[k])?);
            out.extend(mlp_tensors(&format!("q{k}_target"), &self.q_target[k])?);
            out.extend(adam_tensors(
                &format!("adam.q{k}"),
                &self.q_opt[k],
                &self.q[k],
            )?);
        }
        out.extend(adam_tensors("adam.actor", &self.actor_opt, &self.actor)?);
        Ok(out)
    }

    pub fn metadata(&self) -> HashMap<String, String> {
        let mut m = HashMap::new();
        m.insert("kind".into(), "continuous".into());
        m.insert("obs_dim".into(), self.obs_dim.to_string());
        m.insert("act_dim".into(), self.act_dim.to_string());
        m.insert(
            "action_low".into(),
            serde_json::to_string(&self.low).expect("json"),
        );
        m.insert(
            "action_high".into(),
            serde_json::to_string(&self.high).expect("json"),
        );
        m.insert("updates".into(), self.updates.to_string());
        m.insert(
            "temperature".into(),
            serde_json::to_string(&self.temperature).expect("json"),
        );
        m.insert(
            "sac_config".into(),
            serde_json::to_string(&self.cfg).expect("json"),
        );
        m
    }

    pub fn load_state(
        &mut self,
        tensors: &HashMap<String, Tensor>,
        meta: &HashMap<String, String>,
    ) -> Result<()> {
        let r = MetaReader(meta);
        if r.get("kind")? != "continuous" {
            return Err(SacError::Checkpoint(
                "not a continuous-action checkpoint".into(),
            ));
        }
        let (od, ad): (usize, usize) = (parse_meta(&r, "obs_dim")?, parse_meta(&r, "act_dim")?);
        if (od, ad) != (self.obs_dim, self.act_dim) {
            return Err(SacError::Checkpoint(format!(
                "checkpoint is for dims ({od}, {ad}), agent has ({}, {})",
                self.obs_dim, self.act_dim
            )));
        }
        load_mlp("actor", &mut self.actor, tensors)?;
        load_adam("adam.actor", &mut self.actor_opt, tensors)?;
        for k in 0..2 {
            load_mlp(&format!("q{k}"), &mut self.q[k], tensors)?;
            load_mlp(&format!("q{k}_target"), &mut self.q_target[k], tensors)?;
            load_adam(&format!("adam.q{k}"), &mut self.q_opt[k], tensors)?;
        }
        self.updates = parse_meta(&r, "updates")?;
        self.temperature = serde_json::from_str(r.get("temperature")?)
            .map_err(|e| SacError::Checkpoint(format!("temperature: {e}")))?;
        Ok(())
    }
}

fn mean(xs: &[f32]) -> f64 {
    xs.iter().map(|&x| x as f64).sum::<f64>() / xs.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::batch::{BatchSpec, Transition};
    use crate::sac::test_nets::{assert_mostly_moved, assert_same_critics, flat};

    fn agent(cfg: SacConfig) -> ContinuousSac {
        let mut rng = Rng::seed(0);
        ContinuousSac::new(cfg, 3, vec![-2.0], vec![2.0], &mut rng, &Device::Cpu).unwrap()
    }

    fn batch(terminated: bool, truncated: bool) -> Batch {
        let mut b = Batch::with_capacity(
            BatchSpec {
                obs_dim: 3,
                act_dim: 1,
            },
            1,
        );
        b.push(&Transition {
            obs: vec![1.0, 0.0, 0.0],
            action: vec![1.0],
            reward: 1.0,
            next_obs: vec![0.0, 1.0, 0.5],
            terminated,
            truncated,
            actor_id: 0,
            episode_id: 0,
            policy_version: 0,
        });
        b
    }

    /// Runs the target computation of `update` by hand and returns y for one transition.
    /// The whole continuous actor step with 6 action dimensions (HalfCheetah's) against candle
    /// autograd: the critics' action-input gradient slice, the min routing between the twin
    /// critics, the squashed-Gaussian head and the actor's backward give the gradient that
    /// autograd computes for mean(α·log π(a|s) − min(Q0, Q1)(s, a)) with ε held fixed.
    #[test]
    fn six_dimensional_actor_step_matches_autograd() {
        use candle_core::Var;
        let (od, ad, n) = (5usize, 6usize, 16usize);
        let cfg = SacConfig {
            hidden: vec![32, 32],
            ..Default::default()
        };
        let mut rng = Rng::seed(3);
        let mut s = ContinuousSac::new(
            cfg,
            od,
            vec![-1.0; ad],
            vec![1.0; ad],
            &mut rng,
            &Device::Cpu,
        )
        .unwrap();
        // Train the critics a little so the two differ and the min routes both ways.
        let mut b = Batch::with_capacity(
            BatchSpec {
                obs_dim: od,
                act_dim: ad,
            },
            n,
        );
        for i in 0..n {
            b.push(&Transition {
                obs: rng.normal_vec_f32(od),
                action: (0..ad).map(|_| rng.uniform_in(-1.0, 1.0) as f32).collect(),
                reward: i as f32 / 4.0 - 2.0,
                next_obs: rng.normal_vec_f32(od),
                terminated: false,
                truncated: false,
                actor_id: 0,
                episode_id: 0,
                policy_version: 0,
            });
        }
        for _ in 0..20 {
            s.update(&b, &mut rng).unwrap();
        }
        let alpha = 0.37f64;
        let obs_v = rng.normal_vec_f32(n * od);
        let obs = Tensor::from_slice(&obs_v, (n, od), &Device::Cpu).unwrap();
        let (head, cache) = s.actor.forward_cached(&obs).unwrap();
        let eps = rng.normal_vec_f32(n * ad);
        let pi = squash::sample(
            &host(&head).unwrap(),
            ad,
            (s.cfg.log_std_min, s.cfg.log_std_max),
            eps.clone(),
        );
        assert!(
            pi.log_std_free.iter().all(|&f| f),
            "log σ inside its clamp range"
        );
        let (ours, loss) = s.policy_grads(&obs, &cache, &pi, alpha).unwrap();

        // The same loss as one candle graph over the actor's parameters as variables.
        let vars: Vec<Var> = s
            .actor
            .params()
            .iter()
            .map(|p| Var::from_tensor(p).unwrap())
            .collect();
        let mut h = obs.clone();
        let layers = vars.len() / 2;
        for l in 0..layers {
            h = h
                .matmul(vars[2 * l].as_tensor())
                .unwrap()
                .broadcast_add(vars[2 * l + 1].as_tensor())
                .unwrap();
            if l + 1 < layers {
                h = h.relu().unwrap();
            }
        }
        let mu = h.narrow(1, 0, ad).unwrap();
        let log_std = h.narrow(1, ad, ad).unwrap();
        let eps_t = Tensor::from_vec(eps, (n, ad), &Device::Cpu).unwrap();
        let u = (&mu + (log_std.exp().unwrap() * &eps_t).unwrap()).unwrap();
        let a = u.tanh().unwrap();
        // log π = Σ_j −ε²/2 − log σ − ½ log 2π − log(1 − tanh² u)
        let one_minus = (a.sqr().unwrap().neg().unwrap() + 1.0).unwrap();
        let per_dim =
            ((eps_t.sqr().unwrap() * -0.5).unwrap() - &log_std - one_minus.log().unwrap()).unwrap();
        let log_pi = (per_dim.sum(1).unwrap() - 0.918_938_533_204_672_7 * ad as f64).unwrap();
        let x = Tensor::cat(&[&obs, &a], 1).unwrap();
        let q = |m: &Mlp| {
            let mut h = x.clone();
            for (i, l) in m.layers.iter().enumerate() {
                h = h.matmul(&l.w).unwrap().broadcast_add(&l.b).unwrap();
                if i + 1 < m.layers.len() {
                    h = h.relu().unwrap();
                }
            }
            h.squeeze(1).unwrap()
        };
        let (q0, q1) = (q(&s.q[0]), q(&s.q[1]));
        let (h0, h1) = (host(&q0).unwrap(), host(&q1).unwrap());
        let picks0 = h0.iter().zip(&h1).filter(|(a, b)| a <= b).count();
        assert!(
            0 < picks0 && picks0 < n,
            "both critics are the min somewhere: {picks0}/{n}"
        );
        let q_min = q0.minimum(&q1).unwrap();
        let l = ((log_pi * alpha).unwrap() - q_min)
            .unwrap()
            .mean_all()
            .unwrap();
        let theirs_loss = l.to_scalar::<f32>().unwrap() as f64;
        assert!(
            (loss - theirs_loss).abs() < 1e-4 * (1.0 + loss.abs()),
            "loss {loss} vs {theirs_loss}"
        );
        let grads = l.backward().unwrap();
        let mut worst = 0.0f64;
        for (k, (v, g)) in vars.iter().zip(&ours).enumerate() {
            let want = host(&grads.get(v).unwrap().flatten_all().unwrap()).unwrap();
            let got = host(&g.flatten_all().unwrap()).unwrap();
            assert_eq!(want.len(), got.len(), "param {k}");
            let scale = want.iter().map(|x| x.abs()).fold(0f32, f32::max).max(1e-6);
            for (w, o) in want.iter().zip(&got) {
                worst = worst.max(((w - o).abs() / scale) as f64);
            }
        }
        assert!(worst < 1e-4, "largest relative gradient difference {worst}");
    }

    /// The target masks only `terminated`: a truncated transition bootstraps like a normal one,
    /// and a terminated one's target is the reward alone.
    #[test]
    fn target_masks_only_terminated() {
        // Through the update itself: with one transition its critic loss is
        // ½[(Q0 − y)² + (Q1 − y)²] at the critics' values before the step, so the loss says
        // which y the update used. Fresh agents from one seed and one rng stream each.
        let run = |b: &Batch| -> (f64, f64) {
            let mut s = agent(SacConfig::default());
            let x = s
                .critic_input(
                    &Tensor::from_slice(&b.obs, (1, 3), &s.device).unwrap(),
                    &[s.scale(b.action[0], 0)],
                    1,
                )
                .unwrap();
            let q: Vec<f64> = (0..2)
                .map(|k| host(&s.q[k].forward(&x).unwrap()).unwrap()[0] as f64)
                .collect();
            let loss = s.update(b, &mut Rng::seed(1)).unwrap().critic_loss;
            let at_reward = 0.5 * ((q[0] - 1.0).powi(2) + (q[1] - 1.0).powi(2));
            (loss, at_reward)
        };
        let (plain, plain_at_r) = run(&batch(false, false));
        let (trunc, _) = run(&batch(false, true));
        let (term, term_at_r) = run(&batch(true, false));
        // A time-limit end bootstraps exactly as a step inside the episode.
        assert_eq!(plain, trunc);
        // terminated: y = r (the reward is 1), to rounding.
        assert!(
            (term - term_at_r).abs() < 1e-5 * term_at_r.max(1.0),
            "{term} vs {term_at_r}"
        );
        // not terminated: y = r + γ·(...) differs from r.
        assert!((plain - plain_at_r).abs() > 1e-3, "{plain} vs {plain_at_r}");
    }

    /// 64 transitions drawn from `rng`: angle θ uniform in ±3 as (cos θ, sin θ, z[0]) going to
    /// (cos θ, sin θ, z[1]), a uniform action in ±2, reward −θ², every `terminated_every`-th
    /// terminated.
    fn swing_batch(rng: &mut Rng, z: [f32; 2], terminated_every: u32) -> Batch {
        let mut b = Batch::with_capacity(
            BatchSpec {
                obs_dim: 3,
                act_dim: 1,
            },
            64,
        );
        for i in 0..64u32 {
            let th = rng.uniform_in(-3.0, 3.0) as f32;
            b.push(&Transition {
                obs: vec![th.cos(), th.sin(), z[0]],
                action: vec![rng.uniform_in(-2.0, 2.0) as f32],
                reward: -th * th,
                next_obs: vec![th.cos(), th.sin(), z[1]],
                terminated: i.is_multiple_of(terminated_every),
                truncated: false,
                actor_id: 0,
                episode_id: 0,
                policy_version: 0,
            });
        }
        b
    }

    /// Two threads (`parallel`, without the overlap) change only where the work runs: after
    /// three updates every network and α are bit-identical to the one-thread update's.
    #[test]
    fn parallel_update_is_bit_identical_to_one_thread() {
        let cfg = SacConfig {
            hidden: vec![32, 32],
            ..Default::default()
        };
        let b = swing_batch(&mut Rng::seed(11), [0.3, -0.2], 5);
        let (mut one, mut two) = (agent(cfg.clone()), agent(cfg));
        two.parallel = true;
        let (mut r1, mut r2) = (Rng::seed(6), Rng::seed(6));
        for _ in 0..3 {
            let (s1, s2) = (
                one.update(&b, &mut r1).unwrap(),
                two.update(&b, &mut r2).unwrap(),
            );
            assert_eq!(s1.critic_loss, s2.critic_loss);
            assert_eq!(s1.actor_loss, s2.actor_loss);
        }
        assert_eq!(flat(&one.actor), flat(&two.actor));
        assert_same_critics([&one.q, &two.q], [&one.q_target, &two.q_target]);
        assert_eq!(one.temperature.alpha(), two.temperature.alpha());
        assert_eq!(r1, r2, "the same draws");
    }

    /// The overlapped update (`parallel` and `overlap`): the critics step exactly as in the
    /// sequential update, and the policy steps with the gradient taken from the critics before
    /// their step, which is what sets it apart from the sequential order.
    #[test]
    fn overlapped_update_takes_the_policy_gradient_from_the_critics_before_their_step() {
        let cfg = SacConfig {
            hidden: vec![32, 32],
            ..Default::default()
        };
        let b = swing_batch(&mut Rng::seed(11), [0.3, -0.2], 5);
        // One ordinary update first, so that Adam's step depends on the gradient's size (its
        // first step is ±lr whatever the size).
        let warm = || {
            let mut s = agent(cfg.clone());
            s.update(&b, &mut Rng::seed(5)).unwrap();
            s
        };
        let (mut ov, mut seq, mut by_hand) = (warm(), warm(), warm());
        ov.parallel = true;
        ov.overlap = true;
        seq.parallel = true;
        ov.update(&b, &mut Rng::seed(6)).unwrap();
        seq.update(&b, &mut Rng::seed(6)).unwrap();

        // By hand: steps 1–2, the policy's gradient from the critics as they are, its step.
        let mut r = Rng::seed(6);
        let (obs, next_obs, _) = by_hand.batch_inputs(&b).unwrap().unwrap();
        let (head, cache) = by_hand.actor.forward_cached(&obs).unwrap();
        let next_head = host(&by_hand.actor.forward(&next_obs).unwrap()).unwrap();
        let p = by_hand
            .sample_and_target(&head, &b, &next_obs, &next_head, &mut r)
            .unwrap()
            .unwrap();
        let (g, _) = by_hand.policy_grads(&obs, &cache, &p.pi, p.alpha).unwrap();
        by_hand
            .actor_opt
            .step(by_hand.actor.params_mut(), &g)
            .unwrap();

        assert_eq!(flat(&ov.actor), flat(&by_hand.actor));
        assert_same_critics([&ov.q, &seq.q], [&ov.q_target, &seq.q_target]);
        assert_eq!(ov.temperature.alpha(), seq.temperature.alpha());
        assert_mostly_moved(&ov.actor, &seq.actor);
        assert_eq!((ov.updates, seq.updates), (2, 2));
    }

    /// A batch whose critic values are far below the target drives the critic toward it.
    #[test]
    fn updates_reduce_the_critic_loss_on_a_fixed_batch() {
        let mut s = agent(SacConfig {
            learning_rate: 1e-3,
            ..Default::default()
        });
        let mut rng = Rng::seed(3);
        let b = swing_batch(&mut rng, [0.0, 0.1], 2);
        let first = s.update(&b, &mut rng).unwrap();
        let mut last = first;
        for _ in 0..200 {
            last = s.update(&b, &mut rng).unwrap();
        }
        assert!(
            last.critic_loss < 0.2 * first.critic_loss,
            "{first:?} → {last:?}"
        );
        assert_eq!(s.updates, 201);
        assert!(last.alpha < 1.0, "α moves from its initial 1.0");
    }

    /// Noise scale 1 is the policy's own sample, 0 the deterministic action, and the spread of
    /// the actions around the mean grows with the scale.
    #[test]
    fn scaled_actions_interpolate_between_mean_and_samples() {
        let s = agent(SacConfig::default());
        let obs: Vec<f32> = Rng::seed(9).normal_vec_f32(3 * 200);
        let det = s.act(&obs, true, &mut Rng::seed(0)).unwrap();
        let mut r = Rng::seed(4);
        assert_eq!(s.act_scaled(&obs, 0.0, &mut r).unwrap(), det);
        assert_eq!(r, Rng::seed(4), "scale 0 draws nothing");
        assert_eq!(
            s.act_scaled(&obs, 1.0, &mut Rng::seed(4)).unwrap(),
            s.act(&obs, false, &mut Rng::seed(4)).unwrap()
        );
        let spread = |scale: f64| -> f64 {
            let a = s.act_scaled(&obs, scale, &mut Rng::seed(6)).unwrap();
            a.iter()
                .zip(&det)
                .map(|(x, m)| ((x - m) as f64).abs())
                .sum()
        };
        let (s_half, s_one, s_two) = (spread(0.5), spread(1.0), spread(2.0));
        assert!(
            0.0 < s_half && s_half < s_one && s_one < s_two,
            "{s_half} {s_one} {s_two}"
        );
        let wide = s.act_scaled(&obs, 50.0, &mut Rng::seed(6)).unwrap();
        assert!(wide.iter().all(|v| (-2.0..=2.0).contains(v)));
        assert!(s.act_scaled(&obs, -1.0, &mut r).is_err());
        assert!(s.act_scaled(&obs, f64::NAN, &mut r).is_err());
    }

    /// Given draws are the sample's ε: the rng's own draws reproduce `act`, zeros the mode, and a
    /// wrong number of draws is refused.
    #[test]
    fn act_with_noise_puts_the_given_draws_in_the_sample() {
        let s = agent(SacConfig::default());
        let obs: Vec<f32> = Rng::seed(9).normal_vec_f32(3 * 20);
        let eps = Rng::seed(4).normal_vec_f32(20 * s.act_dim);
        assert_eq!(
            s.act_with_noise(&obs, &eps).unwrap(),
            s.act(&obs, false, &mut Rng::seed(4)).unwrap()
        );
        assert_eq!(
            s.act_with_noise(&obs, &vec![0.0; 20 * s.act_dim]).unwrap(),
            s.act(&obs, true, &mut Rng::seed(0)).unwrap()
        );
        let e = s.act_with_noise(&obs, &eps[1..]).unwrap_err();
        assert!(e.to_string().contains("noise values"), "{e}");
    }

    /// The log-probs of `act_with_log_prob` are the update's formula on the same pre-tanh
    /// sample, its actions are `act`'s, and the deterministic one is the density at the mode.
    #[test]
    fn act_with_log_prob_matches_the_update_formula() {
        let s = agent(SacConfig::default());
        let obs: Vec<f32> = Rng::seed(11).normal_vec_f32(3 * 50);
        let (a, lp) = s
            .act_with_log_prob(&obs, false, &mut Rng::seed(12))
            .unwrap();
        assert_eq!(a, s.act(&obs, false, &mut Rng::seed(12)).unwrap());
        assert_eq!(lp.len(), 50);
        // The update's path: head → sample_head with the same RNG state.
        let x = Tensor::from_slice(&obs, (50, 3), &s.device).unwrap();
        let head = host(&s.actor.forward(&x).unwrap()).unwrap();
        let pi = s.sample_head(&head, &mut Rng::seed(12));
        for i in 0..50 {
            // And by hand from the pre-tanh value u = μ + σ·ε.
            let ls = head[2 * i + 1].clamp(s.cfg.log_std_min, s.cfg.log_std_max) as f64;
            let e = pi.eps[i] as f64;
            let u = head[2 * i] as f64 + ls.exp() * e;
            let want = squash::log_prob_dim(e, ls, u);
            assert!((lp[i] as f64 - want).abs() < 1e-4, "{} vs {want}", lp[i]);
            assert!((lp[i] - pi.log_prob[i]).abs() < 1e-6);
            assert!((a[i] as f64 - 2.0 * u.tanh()).abs() < 1e-5);
        }
        let mut r = Rng::seed(3);
        let (ad, lpd) = s.act_with_log_prob(&obs, true, &mut r).unwrap();
        assert_eq!(r, Rng::seed(3), "deterministic draws nothing");
        assert_eq!(ad, s.act(&obs, true, &mut Rng::seed(0)).unwrap());
        for i in 0..50 {
            let ls = head[2 * i + 1].clamp(s.cfg.log_std_min, s.cfg.log_std_max) as f64;
            let want = squash::log_prob_dim(0.0, ls, head[2 * i] as f64);
            assert!((lpd[i] as f64 - want).abs() < 1e-4);
            assert!(lpd[i].is_finite());
        }
    }

    /// `log_prob` of the actions `act_with_log_prob` sampled gives back its log-probs (up to
    /// the f32 round trip through the env's scale), and bound actions stay finite.
    #[test]
    fn log_prob_of_given_actions_inverts_the_sample() {
        let s = agent(SacConfig::default());
        let obs: Vec<f32> = Rng::seed(21).normal_vec_f32(3 * 40);
        let (a, lp) = s
            .act_with_log_prob(&obs, false, &mut Rng::seed(22))
            .unwrap();
        let back = s.log_prob(&obs, &a).unwrap();
        for i in 0..40 {
            if a[i].abs() < 1.9 {
                assert!(
                    (back[i] - lp[i]).abs() < 1e-2,
                    "{i}: {} vs {}",
                    back[i],
                    lp[i]
                );
            }
        }
        let edge = s.log_prob(&obs[..6], &[2.0, -2.0]).unwrap();
        assert!(edge.iter().all(|v| v.is_finite()), "{edge:?}");
        assert!(s.log_prob(&obs[..6], &[1.0]).is_err());
    }

    #[test]
    fn actions_respect_the_env_bounds() {
        let s = agent(SacConfig::default());
        let mut rng = Rng::seed(5);
        let obs: Vec<f32> = rng.normal_vec_f32(3 * 100);
        for det in [false, true] {
            let a = s.act(&obs, det, &mut rng).unwrap();
            assert_eq!(a.len(), 100);
            assert!(a.iter().all(|v| (-2.0..=2.0).contains(v)));
        }
    }
}
