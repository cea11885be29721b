//! SAC for discrete actions (Christodoulou 2019): the policy is a softmax over logits, the
//! critics output one Q per action, and expectations over actions are computed exactly.
//!
//! - y = r + γ(1 − terminated)·Σ_a π(a|s′)·(min_i Q_targ,i(s′, a) − α·log π(a|s′))
//! - critics: ½·Σ_i mean (Q_i(s, a_t) − y)²
//! - policy: mean_s Σ_a π(a|s)·(α·log π(a|s) − min_i Q_i(s, a)); with f_a the bracket and
//!   L_s = Σ_a π_a f_a, ∂L_s/∂z_k = π_k·(f_k − L_s) for logits z.
//! - α: ∂J/∂log α = H(π) − H̄ with H̄ = `target_entropy_scale`·ln n.

use super::checkpoint::{adam_tensors, load_adam, load_mlp, mlp_tensors, parse_meta, MetaReader};
use super::{
    host, join, step_critics, td_errors, update_targets, Result, SacConfig, SacError, Temperature,
    UpdateStats,
};
use crate::batch::Batch;
use crate::nn::{flatten_grads, Adam, Mlp};
use crate::rng::Rng;
use candle_core::{Device, Tensor};
use std::collections::HashMap;

/// The discrete-action agent.
#[derive(Debug)]
pub struct DiscreteSac {
    pub cfg: SacConfig,
    pub obs_dim: usize,
    pub n_actions: usize,
    pub device: Device,
    /// obs → hidden → n logits.
    pub actor: Mlp,
    /// obs → hidden → n Q values, twice.
    pub q: [Mlp; 2],
    pub q_target: [Mlp; 2],
    pub actor_opt: Adam,
    pub q_opt: [Adam; 2],
    pub temperature: Temperature,
    pub updates: u64,
    /// Per transition of the last completed update: ½(|Q0 − y| + |Q1 − y|) at the taken
    /// actions, before the critics' step (prioritized replay's priorities).
    pub td_errors: Vec<f32>,
    /// Run the update's independent work on two threads: the twin critics, and the forward
    /// passes before their step (bit-identical results). Off in a new agent; `train`, `up`
    /// and `learner` turn it on where the process may use two CPUs (`--parallel-critics`).
    pub parallel: bool,
    /// With `parallel`: the policy's gradient beside the critics' backward passes, from the
    /// critics' values before their step (the ones their losses use), instead of from a
    /// second forward through the stepped critics (see [`crate::sac::Sac::set_overlap`]).
    pub overlap: bool,
}

/// What one critic's half of the update leaves: its loss and Q sum over the batch, the loss's
/// gradient (in params order), and Q at the taken actions.
struct CriticPass {
    loss: f64,
    q_sum: f64,
    grads: Vec<Tensor>,
    taken: Vec<f32>,
}

/// Row-wise softmax probabilities and log-probabilities of `logits` (`B × n`).
pub fn log_softmax_rows(logits: &[f32], n: usize) -> (Vec<f32>, Vec<f32>) {
    let mut p = Vec::with_capacity(logits.len());
    let mut lp = Vec::with_capacity(logits.len());
    for row in logits.chunks(n) {
        let m = row.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b)) as f64;
        let lse = m + row.iter().map(|&z| (z as f64 - m).exp()).sum::<f64>().ln();
        for &z in row {
            let l = z as f64 - lse;
            lp.push(l as f32);
            p.push(l.exp() as f32);
        }
    }
    (p, lp)
}

/// Critic `q`'s values on `obs` (`B × n`, row-major, on the host) and its forward cache.
fn q_forward(q: &Mlp, obs: &Tensor) -> Result<(Vec<f32>, crate::nn::MlpCache)> {
    let (qk, cache) = q.forward_cached(obs)?;
    Ok((host(&qk)?, cache))
}

impl DiscreteSac {
    pub fn new(
        cfg: SacConfig,
        obs_dim: usize,
        n_actions: usize,
        rng: &mut Rng,
        device: &Device,
    ) -> Result<Self> {
        if n_actions < 2 {
            return Err(SacError::Config(
                "discrete SAC needs at least 2 actions".into(),
            ));
        }
        let sizes: Vec<usize> = std::iter::once(obs_dim)
            .chain(cfg.hidden.iter().copied())
            .chain(std::iter::once(n_actions))
            .collect();
        let actor = Mlp::new(&sizes, rng, device)?;
        let q = [
            Mlp::new(&sizes, rng, device)?,
            Mlp::new(&sizes, rng, device)?,
        ];
        let q_target = [q[0].deep_clone()?, q[1].deep_clone()?];
        let adam = cfg.adam();
        let target_entropy = cfg
            .target_entropy
            .unwrap_or(cfg.target_entropy_scale * (n_actions as f64).ln());
        Ok(Self {
            actor_opt: Adam::new(adam, &actor.params())?,
            q_opt: [
                Adam::new(adam, &q[0].params())?,
                Adam::new(adam, &q[1].params())?,
            ],
            temperature: Temperature::new(cfg.ent_coef, target_entropy),
            cfg,
            obs_dim,
            n_actions,
            device: device.clone(),
            actor,
            q,
            q_target,
            updates: 0,
            td_errors: Vec::new(),
            parallel: false,
            overlap: false,
        })
    }

    /// Action indices (as f32) for `obs`: argmax of the logits, or a draw from the softmax.
    pub fn act(&self, obs: &[f32], deterministic: bool, rng: &mut Rng) -> Result<Vec<f32>> {
        let b = obs.len() / self.obs_dim;
        let x = Tensor::from_slice(obs, (b, self.obs_dim), &self.device)?;
        let logits = host(&self.actor.forward(&x)?)?;
        let (p, _) = log_softmax_rows(&logits, self.n_actions);
        Ok((0..b)
            .map(|i| {
                let row = &p[i * self.n_actions..(i + 1) * self.n_actions];
                let a = if deterministic {
                    argmax(row)
                } else {
                    draw(row, rng)
                };
                a as f32
            })
            .collect())
    }

    /// [`DiscreteSac::act`] together with log π(a|s) per row of the chosen indices (the log
    /// softmax of the logits): the same draws from `rng` and the same actions as `act`.
    pub fn act_with_log_prob(
        &self,
        obs: &[f32],
        deterministic: bool,
        rng: &mut Rng,
    ) -> Result<(Vec<f32>, Vec<f32>)> {
        let b = obs.len() / self.obs_dim;
        let na = self.n_actions;
        let x = Tensor::from_slice(obs, (b, self.obs_dim), &self.device)?;
        let logits = host(&self.actor.forward(&x)?)?;
        let (p, lp) = log_softmax_rows(&logits, na);
        let mut actions = Vec::with_capacity(b);
        let mut log_probs = Vec::with_capacity(b);
        for i in 0..b {
            let row = &p[i * na..(i + 1) * na];
            let a = if deterministic {
                argmax(row)
            } else {
                draw(row, rng)
            };
            actions.push(a as f32);
            log_probs.push(lp[i * na + a]);
        }
        Ok((actions, log_probs))
    }

    /// Action indices (as f32) for `obs` drawn from the softmax at temperature `temperature`:
    /// π_T(a|s) ∝ exp(z_a / T) for logits z. T = 1 is exactly [`DiscreteSac::act`]'s draw (the
    /// same draws from `rng`), T = 0 the argmax (no draws), T > 1 flatter, T < 1 greedier. Used
    /// by actors' exploration arms; `temperature` must be finite and ≥ 0.
    pub fn act_scaled(&self, obs: &[f32], temperature: f64, rng: &mut Rng) -> Result<Vec<f32>> {
        if !(temperature.is_finite() && temperature >= 0.0) {
            return Err(SacError::Config(format!(
                "temperature {temperature} must be finite and >= 0"
            )));
        }
        if temperature == 0.0 {
            return self.act(obs, true, rng);
        }
        let b = obs.len() / self.obs_dim;
        let x = Tensor::from_slice(obs, (b, self.obs_dim), &self.device)?;
        let mut logits = host(&self.actor.forward(&x)?)?;
        if temperature != 1.0 {
            logits
                .iter_mut()
                .for_each(|z| *z = (*z as f64 / temperature) as f32);
        }
        let (p, _) = log_softmax_rows(&logits, self.n_actions);
        Ok(p.chunks(self.n_actions)
            .map(|row| draw(row, rng) as f32)
            .collect())
    }

    pub fn update(&mut self, batch: &Batch, _rng: &mut Rng) -> Result<UpdateStats> {
        let b = batch.len();
        let (od, na) = (self.obs_dim, self.n_actions);
        if b == 0 || batch.obs_dim != od || batch.act_dim != 1 {
            return Err(SacError::Config(format!(
                "batch of {b} with dims ({}, {}) for an agent with ({od}, 1)",
                batch.obs_dim, batch.act_dim
            )));
        }
        let actions: Vec<usize> = batch
            .action
            .iter()
            .map(|&a| {
                if a >= 0.0 && (a as usize) < na && a.fract() == 0.0 {
                    Ok(a as usize)
                } else {
                    Err(SacError::Config(format!("action {a} is not in 0..{na}")))
                }
            })
            .collect::<Result<_>>()?;
        // Non-finite guard: anything not finite skips the update before it changes a weight.
        if batch.validate().is_err() {
            return Ok(UpdateStats::skipped("batch", self.temperature.alpha()));
        }
        let dev = &self.device;
        let obs = Tensor::from_slice(&batch.obs, (b, od), dev)?;
        let next_obs = Tensor::from_slice(&batch.next_obs, (b, od), dev)?;

        // The four forward passes that need no critic step: π on s (kept for the policy
        // step) and on s′, and both target critics on s′; with `parallel` on two threads (no
        // draws, so the results are the same either way).
        let (actor, [t0, t1]) = (&self.actor, &self.q_target);
        let host_fwd = |m: &Mlp| host(&m.forward(&next_obs)?);
        let ((now, next), (qt0, qt1)) = join(
            self.parallel,
            || {
                join(
                    self.parallel,
                    || actor.forward_cached(&obs).map_err(SacError::from),
                    || host_fwd(actor),
                )
            },
            || join(self.parallel, || host_fwd(t0), || host_fwd(t1)),
        );
        let ((logits, actor_cache), next_logits, qt0, qt1) = (now?, next?, qt0?, qt1?);

        // π(·|s); α from its entropy.
        let (p, lp) = log_softmax_rows(&host(&logits)?, na);
        let entropy = -p.iter().zip(&lp).map(|(p, l)| (p * l) as f64).sum::<f64>() / b as f64;
        if !entropy.is_finite() {
            return Ok(UpdateStats::skipped("entropy", self.temperature.alpha()));
        }
        let temperature = self.temperature.clone();
        let alpha_loss = self.temperature.loss(entropy);
        let alpha = self.temperature.step(&self.cfg.adam(), entropy);

        // Soft target with the exact expectation over next actions.
        let (pn, lpn) = log_softmax_rows(&next_logits, na);
        let gamma = self.cfg.gamma as f32;
        let y: Vec<f32> = (0..b)
            .map(|i| {
                let v: f32 = (0..na)
                    .map(|a| {
                        let k = i * na + a;
                        pn[k] * (qt0[k].min(qt1[k]) - alpha as f32 * lpn[k])
                    })
                    .sum();
                let not_done = if batch.terminated[i] { 0.0 } else { 1.0 };
                batch.reward[i] + gamma * not_done * v
            })
            .collect();
        if y.iter().any(|v| !v.is_finite()) {
            self.temperature = temperature;
            return Ok(UpdateStats::skipped("target", alpha));
        }

        // Critics on the taken actions; both gradients before either steps. Overlapped, the
        // policy's gradient is taken beside the critics' backward passes, with the Q values
        // of their forward passes (before their step) as its constants.
        let critic_back = |q: &Mlp, qk: &[f32], cache: &crate::nn::MlpCache| {
            self.critic_grads(q, qk, cache, &actions, &y, &batch.weights)
        };
        let [q0, q1] = &self.q;
        let par = self.parallel;
        let (c0, c1, early) = if par && self.overlap {
            let (f0, f1) = join(par, || q_forward(q0, &obs), || q_forward(q1, &obs));
            let ((qk0, cache0), (qk1, cache1)) = (f0?, f1?);
            let ((r0, r1), pg) = join(
                par,
                || {
                    join(
                        par,
                        || critic_back(q0, &qk0, &cache0),
                        || critic_back(q1, &qk1, &cache1),
                    )
                },
                || self.policy_grads(&actor_cache, &p, &lp, alpha, [&qk0, &qk1]),
            );
            (r0?, r1?, Some(pg?))
        } else {
            let critic = |q: &Mlp| {
                let (qk, cache) = q_forward(q, &obs)?;
                critic_back(q, &qk, &cache)
            };
            let (r0, r1) = join(par, || critic(q0), || critic(q1));
            (r0?, r1?, None)
        };
        let (critic_loss, q_sum) = (c0.loss + c1.loss, c0.q_sum + c1.q_sum);
        if !critic_loss.is_finite() {
            self.temperature = temperature;
            return Ok(UpdateStats::skipped("critic loss", alpha));
        }
        step_critics(&mut self.q, &mut self.q_opt, [&c0.grads, &c1.grads], par)?;

        // Policy: overlapped, its gradient is in hand; else from the updated critics' values.
        let (grads, actor_loss) = match early {
            Some(g) => g,
            None => {
                let qk0 = host(&self.q[0].forward(&obs)?)?;
                let qk1 = host(&self.q[1].forward(&obs)?)?;
                self.policy_grads(&actor_cache, &p, &lp, alpha, [&qk0, &qk1])?
            }
        };
        if !actor_loss.is_finite() {
            self.temperature = temperature;
            return Ok(UpdateStats::skipped("policy loss", alpha));
        }
        self.actor_opt.step(self.actor.params_mut(), &grads)?;

        td_errors(&c0.taken, &c1.taken, &y, &mut self.td_errors);
        self.updates += 1;
        update_targets(&mut self.q_target, &self.q, self.updates, &self.cfg)?;
        Ok(UpdateStats {
            critic_loss,
            actor_loss,
            alpha,
            alpha_loss,
            entropy,
            q_mean: q_sum / (2 * b) as f64,
            skipped: None,
        })
    }

    /// Critic `q`'s loss ½·mean_i w_i·(Q(s_i)[a_i] − y_i)² (w = 1 when `weights` is empty,
    /// else prioritized replay's importance weights), the sum of its Q at the taken actions,
    /// the loss's gradient with respect to its parameters (in the order of its params):
    /// ∂/∂Q(s_i)[a] is w_i·(Q − y_i)/B at a = a_i and 0 at the other actions, and Q at the
    /// taken actions; from `q`'s forward pass on the batch (`qk`, `cache`: [`q_forward`]).
    fn critic_grads(
        &self,
        q: &Mlp,
        qk: &[f32],
        cache: &crate::nn::MlpCache,
        actions: &[usize],
        y: &[f32],
        weights: &[f32],
    ) -> Result<CriticPass> {
        let (b, na) = (actions.len(), self.n_actions);
        let mut dq = vec![0f32; b * na];
        let (mut loss, mut q_sum) = (0.0, 0.0);
        let mut taken = Vec::with_capacity(b);
        for i in 0..b {
            let e = qk[i * na + actions[i]] - y[i];
            if weights.is_empty() {
                dq[i * na + actions[i]] = e / b as f32;
                loss += 0.5 * (e as f64).powi(2) / b as f64;
            } else {
                dq[i * na + actions[i]] = weights[i] * e / b as f32;
                loss += 0.5 * weights[i] as f64 * (e as f64).powi(2) / b as f64;
            }
            q_sum += qk[i * na + actions[i]] as f64;
            taken.push(qk[i * na + actions[i]]);
        }
        let dq = Tensor::from_vec(dq, (b, na), &self.device)?;
        let (grads, _) = q.backward(cache, &dq, true, false)?;
        Ok(CriticPass {
            loss,
            q_sum,
            grads: flatten_grads(grads),
            taken,
        })
    }

    /// The policy loss mean_s Σ_a π(a|s)·(α·log π(a|s) − min_i Q_i(s, a)) with the critics'
    /// values `q` (each `B × n`, row-major) as constants, and its gradient with respect to the
    /// actor's parameters, for the actor's output on the batch (`actor_cache`, whose softmax
    /// is `p`, `lp`): through the logits, ∂L_s/∂z_k = π_k·(f_k − L_s).
    fn policy_grads(
        &self,
        actor_cache: &crate::nn::MlpCache,
        p: &[f32],
        lp: &[f32],
        alpha: f64,
        q: [&[f32]; 2],
    ) -> Result<(Vec<Tensor>, f64)> {
        let na = self.n_actions;
        let b = p.len() / na;
        let [q0, q1] = q;
        let mut dz = vec![0f32; b * na];
        let mut actor_loss = 0.0f64;
        for i in 0..b {
            let row = i * na..(i + 1) * na;
            let f: Vec<f64> = row
                .clone()
                .map(|k| alpha * lp[k] as f64 - q0[k].min(q1[k]) as f64)
                .collect();
            let l_s: f64 = row.clone().zip(&f).map(|(k, f)| p[k] as f64 * f).sum();
            actor_loss += l_s / b as f64;
            for (j, k) in row.enumerate() {
                dz[k] = (p[k] as f64 * (f[j] - l_s) / b as f64) as f32;
            }
        }
        let dz = Tensor::from_vec(dz, (b, na), &self.device)?;
        let (grads, _) = self.actor.backward(actor_cache, &dz, true, false)?;
        Ok((flatten_grads(grads), actor_loss))
    }

    /// Checkpoint tensors, named as for the continuous agent (see `checkpoint`).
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
        m.insert("kind".into(), "discrete".into());
        m.insert("obs_dim".into(), self.obs_dim.to_string());
        m.insert("n_actions".into(), self.n_actions.to_string());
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
        if r.get("kind")? != "discrete" {
            return Err(SacError::Checkpoint(
                "not a discrete-action checkpoint".into(),
            ));
        }
        let (od, na): (usize, usize) = (parse_meta(&r, "obs_dim")?, parse_meta(&r, "n_actions")?);
        if (od, na) != (self.obs_dim, self.n_actions) {
            return Err(SacError::Checkpoint(format!(
                "checkpoint is for ({od} obs, {na} actions), agent has ({}, {})",
                self.obs_dim, self.n_actions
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

/// An index drawn from the probabilities `row` by inverse CDF (one uniform draw).
fn draw(row: &[f32], rng: &mut Rng) -> usize {
    let u = rng.uniform() as f32;
    let mut acc = 0.0;
    row.iter()
        .position(|&pa| {
            acc += pa;
            u < acc
        })
        .unwrap_or(row.len() - 1)
}

fn argmax(xs: &[f32]) -> usize {
    xs.iter()
        .enumerate()
        .fold((0, f32::NEG_INFINITY), |(bi, bv), (i, &v)| {
            if v > bv {
                (i, v)
            } else {
                (bi, bv)
            }
        })
        .0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::batch::{BatchSpec, Transition};
    use crate::sac::test_nets::{assert_mostly_moved, assert_same_critics, flat};
    use candle_core::Var;

    /// `m`'s forward pass over `vars` (its parameters as variables, in params order).
    fn forward_vars(x: &Tensor, vars: &[Var]) -> Tensor {
        let mut h = x.clone();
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
        h
    }

    /// The worst relative difference between our gradients and autograd's for `vars`.
    fn worst(ours: &[Tensor], grads: &candle_core::backprop::GradStore, vars: &[Var]) -> f64 {
        let mut worst = 0f64;
        for (g, v) in ours.iter().zip(vars) {
            let a = host(&grads.get(v.as_tensor()).unwrap().flatten_all().unwrap()).unwrap();
            let o = host(&g.flatten_all().unwrap()).unwrap();
            let scale = a.iter().fold(1e-6f32, |m, x| m.max(x.abs())) as f64;
            for (x, y) in a.iter().zip(&o) {
                worst = worst.max((*x as f64 - *y as f64).abs() / scale);
            }
        }
        worst
    }

    /// `b` transitions of random observations and actions in `0..na`, rewards rising from −2
    /// and every fifth one terminal.
    fn random_batch(rng: &mut Rng, od: usize, na: usize, b: usize) -> Batch {
        let mut batch = Batch::with_capacity(
            BatchSpec {
                obs_dim: od,
                act_dim: 1,
            },
            b,
        );
        for i in 0..b {
            batch.push(&Transition {
                obs: rng.normal_vec_f32(od),
                action: vec![rng.below(na) as f32],
                reward: i as f32 / 6.0 - 2.0,
                next_obs: rng.normal_vec_f32(od),
                terminated: i % 5 == 0,
                truncated: false,
                actor_id: 0,
                episode_id: 0,
                policy_version: 0,
            });
        }
        batch
    }

    /// Two threads (`parallel`, without the overlap) change only where the work runs: after
    /// three updates every network and α are bit-identical to the one-thread update's.
    #[test]
    fn parallel_update_is_bit_identical_to_one_thread() {
        let (od, na, b) = (4usize, 3usize, 32usize);
        let cfg = SacConfig {
            hidden: vec![32, 32],
            ..Default::default()
        };
        let batch = random_batch(&mut Rng::seed(21), od, na, b);
        let new = || DiscreteSac::new(cfg.clone(), od, na, &mut Rng::seed(4), &Device::Cpu);
        let (mut one, mut two) = (new().unwrap(), new().unwrap());
        two.parallel = true;
        for _ in 0..3 {
            let s1 = one.update(&batch, &mut Rng::seed(6)).unwrap();
            let s2 = two.update(&batch, &mut Rng::seed(6)).unwrap();
            assert_eq!(
                (s1.critic_loss, s1.actor_loss),
                (s2.critic_loss, s2.actor_loss)
            );
        }
        assert_eq!(flat(&one.actor), flat(&two.actor));
        assert_same_critics([&one.q, &two.q], [&one.q_target, &two.q_target]);
        assert_eq!(one.temperature.alpha(), two.temperature.alpha());
        assert_eq!(one.td_errors, two.td_errors);
    }

    /// The overlapped update (`parallel` and `overlap`): the critics step exactly as in the
    /// sequential update, and the policy steps with the gradient taken from the critics'
    /// values before their step, which is what sets it apart from the sequential order.
    #[test]
    fn overlapped_update_takes_the_policy_gradient_from_the_critics_before_their_step() {
        let (od, na, b) = (4usize, 3usize, 32usize);
        let cfg = SacConfig {
            hidden: vec![32, 32],
            ..Default::default()
        };
        let batch = random_batch(&mut Rng::seed(21), od, na, b);
        // One ordinary update first, so that Adam's step depends on the gradient's size.
        let warm = || {
            let mut s =
                DiscreteSac::new(cfg.clone(), od, na, &mut Rng::seed(4), &Device::Cpu).unwrap();
            s.update(&batch, &mut Rng::seed(5)).unwrap();
            s
        };
        let (mut ov, mut seq, mut by_hand) = (warm(), warm(), warm());
        ov.parallel = true;
        ov.overlap = true;
        seq.parallel = true;
        let so = ov.update(&batch, &mut Rng::seed(6)).unwrap();
        let ss = seq.update(&batch, &mut Rng::seed(6)).unwrap();
        assert_eq!((so.skipped, ss.skipped), (None, None));
        assert_eq!(so.alpha, ss.alpha);
        assert_eq!(so.critic_loss, ss.critic_loss);

        // By hand: the policy's gradient from the critics as they are (α as the update
        // stepped it), then its step.
        let obs = Tensor::from_slice(&batch.obs, (b, od), &Device::Cpu).unwrap();
        let (logits, cache) = by_hand.actor.forward_cached(&obs).unwrap();
        let (p, lp) = log_softmax_rows(&host(&logits).unwrap(), na);
        let q0 = host(&by_hand.q[0].forward(&obs).unwrap()).unwrap();
        let q1 = host(&by_hand.q[1].forward(&obs).unwrap()).unwrap();
        let (g, loss) = by_hand
            .policy_grads(&cache, &p, &lp, so.alpha, [&q0, &q1])
            .unwrap();
        by_hand
            .actor_opt
            .step(by_hand.actor.params_mut(), &g)
            .unwrap();

        assert_eq!(so.actor_loss, loss);
        assert_eq!(flat(&ov.actor), flat(&by_hand.actor));
        assert_same_critics([&ov.q, &seq.q], [&ov.q_target, &seq.q_target]);
        assert_eq!(ov.td_errors, seq.td_errors);
        assert_mostly_moved(&ov.actor, &seq.actor);
        assert_eq!((ov.updates, seq.updates), (2, 2));
    }

    /// Both halves of the discrete update against candle autograd, end to end from the
    /// update's own functions: the critic's gradient of ½·mean (Q(s)[a] − y)² (only the taken
    /// action's output gets a gradient), and the policy's gradient of
    /// mean_s Σ_a π(a|s)·(α log π(a|s) − min_i Q_i(s, a)) through the softmax, with critics
    /// trained until each is the min somewhere.
    #[test]
    fn discrete_update_gradients_match_autograd() {
        let (od, na, b) = (4usize, 3usize, 24usize);
        let cfg = SacConfig {
            hidden: vec![32, 32],
            ..Default::default()
        };
        let mut rng = Rng::seed(4);
        let mut s = DiscreteSac::new(cfg, od, na, &mut rng, &Device::Cpu).unwrap();
        let batch = random_batch(&mut rng, od, na, b);
        for _ in 0..20 {
            s.update(&batch, &mut rng).unwrap();
        }
        let obs_v = rng.normal_vec_f32(b * od);
        let obs = Tensor::from_slice(&obs_v, (b, od), &Device::Cpu).unwrap();
        let actions: Vec<usize> = (0..b).map(|_| rng.below(na)).collect();
        let y: Vec<f32> = (0..b).map(|_| rng.normal() as f32).collect();
        let mask: Vec<f32> = (0..b * na)
            .map(|k| if actions[k / na] == k % na { 1.0 } else { 0.0 })
            .collect();
        let mask = Tensor::from_vec(mask, (b, na), &Device::Cpu).unwrap();
        let y_t = Tensor::from_slice(&y, b, &Device::Cpu).unwrap();

        // Critic 1.
        let (qk, cache) = q_forward(&s.q[1], &obs).unwrap();
        let pass = s
            .critic_grads(&s.q[1], &qk, &cache, &actions, &y, &[])
            .unwrap();
        let (loss, ours) = (pass.loss, pass.grads);
        let vars: Vec<Var> = s.q[1]
            .params()
            .iter()
            .map(|p| Var::from_tensor(p).unwrap())
            .collect();
        let taken = (forward_vars(&obs, &vars) * &mask).unwrap().sum(1).unwrap();
        let l = ((taken - &y_t).unwrap().sqr().unwrap().mean_all().unwrap() * 0.5).unwrap();
        let theirs = l.to_scalar::<f32>().unwrap() as f64;
        assert!(
            (loss - theirs).abs() < 1e-5 * theirs.abs().max(1.0),
            "{loss} vs {theirs}"
        );
        let w = worst(&ours, &l.backward().unwrap(), &vars);
        assert!(w < 1e-4, "critic gradient: worst relative difference {w}");

        // Policy.
        let alpha = 0.29f64;
        let (logits, cache) = s.actor.forward_cached(&obs).unwrap();
        let (p, lp) = log_softmax_rows(&host(&logits).unwrap(), na);
        let q0 = host(&s.q[0].forward(&obs).unwrap()).unwrap();
        let q1 = host(&s.q[1].forward(&obs).unwrap()).unwrap();
        let (ours, loss) = s.policy_grads(&cache, &p, &lp, alpha, [&q0, &q1]).unwrap();
        let picks0 = q0.iter().zip(&q1).filter(|(a, b)| a <= b).count();
        assert!(
            0 < picks0 && picks0 < b * na,
            "both critics are the min: {picks0}"
        );
        let q_min: Vec<f32> = q0.iter().zip(&q1).map(|(a, b)| a.min(*b)).collect();
        let q_min = Tensor::from_vec(q_min, (b, na), &Device::Cpu).unwrap();
        let vars: Vec<Var> = s
            .actor
            .params()
            .iter()
            .map(|p| Var::from_tensor(p).unwrap())
            .collect();
        let z = forward_vars(&obs, &vars);
        let lse = z.exp().unwrap().sum_keepdim(1).unwrap().log().unwrap();
        let log_pi = z.broadcast_sub(&lse).unwrap();
        let pi = log_pi.exp().unwrap();
        let inner = ((log_pi * alpha).unwrap() - q_min).unwrap();
        let l = (pi * inner).unwrap().sum(1).unwrap().mean_all().unwrap();
        let theirs = l.to_scalar::<f32>().unwrap() as f64;
        assert!(
            (loss - theirs).abs() < 1e-4 * theirs.abs().max(1.0),
            "{loss} vs {theirs}"
        );
        let w = worst(&ours, &l.backward().unwrap(), &vars);
        assert!(w < 1e-4, "policy gradient: worst relative difference {w}");
    }

    /// Temperature 1 is the policy's own draw, 0 the argmax, and a high temperature spreads the
    /// draws over all actions.
    #[test]
    fn temperature_scaled_actions() {
        let mut rng = Rng::seed(0);
        let s = DiscreteSac::new(
            SacConfig::default(),
            4,
            3,
            &mut rng,
            &candle_core::Device::Cpu,
        )
        .unwrap();
        let obs: Vec<f32> = Rng::seed(2).normal_vec_f32(4 * 300);
        let greedy = s.act(&obs, true, &mut Rng::seed(0)).unwrap();
        let mut r = Rng::seed(7);
        assert_eq!(s.act_scaled(&obs, 0.0, &mut r).unwrap(), greedy);
        assert_eq!(r, Rng::seed(7), "temperature 0 draws nothing");
        assert_eq!(
            s.act_scaled(&obs, 1.0, &mut Rng::seed(7)).unwrap(),
            s.act(&obs, false, &mut Rng::seed(7)).unwrap()
        );
        let agree = |t: f64| -> usize {
            let a = s.act_scaled(&obs, t, &mut Rng::seed(8)).unwrap();
            a.iter().zip(&greedy).filter(|(x, g)| x == g).count()
        };
        // Near-zero temperature is almost greedy; a very high one is almost uniform (1/3).
        assert!(agree(1e-4) >= 295, "{}", agree(1e-4));
        let hot = agree(1e4);
        assert!((60..140).contains(&hot), "{hot}");
        let a = s.act_scaled(&obs, 1e4, &mut Rng::seed(8)).unwrap();
        assert!((0..3).all(|k| a.contains(&(k as f32))));
        assert!(s.act_scaled(&obs, -0.5, &mut r).is_err());
    }

    /// The log-probs are those of the chosen indices, the actions `act`'s, and the
    /// probabilities of all actions (the chosen log-prob for each forced choice) sum to 1.
    #[test]
    fn act_with_log_prob_is_the_log_softmax_of_the_choice() {
        let s = DiscreteSac::new(
            SacConfig::default(),
            4,
            3,
            &mut Rng::seed(1),
            &candle_core::Device::Cpu,
        )
        .unwrap();
        let obs: Vec<f32> = Rng::seed(2).normal_vec_f32(4 * 40);
        for det in [false, true] {
            let (a, lp) = s.act_with_log_prob(&obs, det, &mut Rng::seed(5)).unwrap();
            assert_eq!(a, s.act(&obs, det, &mut Rng::seed(5)).unwrap());
            assert_eq!(lp.len(), 40);
            assert!(lp.iter().all(|l| l.is_finite() && *l <= 0.0));
        }
        let x = Tensor::from_slice(&obs, (40, 4), &s.device).unwrap();
        let logits = host(&s.actor.forward(&x).unwrap()).unwrap();
        let (_, lp_all) = log_softmax_rows(&logits, 3);
        let (a, lp) = s.act_with_log_prob(&obs, false, &mut Rng::seed(6)).unwrap();
        for i in 0..40 {
            assert_eq!(lp[i], lp_all[i * 3 + a[i] as usize]);
            let total: f64 = (0..3).map(|k| (lp_all[i * 3 + k] as f64).exp()).sum();
            assert!((total - 1.0).abs() < 1e-5, "{total}");
        }
        // Every index drawn at some point: sum exp(log π) over the distinct choices of one row.
        let row = &obs[..4];
        let mut seen = [None::<f32>; 3];
        let mut r = Rng::seed(7);
        for _ in 0..500 {
            let (a, lp) = s.act_with_log_prob(row, false, &mut r).unwrap();
            seen[a[0] as usize] = Some(lp[0]);
        }
        let total: f64 = seen.iter().map(|l| (l.expect("drawn") as f64).exp()).sum();
        assert!((total - 1.0).abs() < 1e-5, "{total}");
    }

    #[test]
    fn log_softmax_rows_sum_to_one_and_are_stable() {
        let (p, lp) = log_softmax_rows(&[1000.0, 1001.0, -5.0, 0.0], 2);
        assert!((p[0] + p[1] - 1.0).abs() < 1e-6);
        assert!((p[2] + p[3] - 1.0).abs() < 1e-6);
        assert!(lp.iter().all(|l| l.is_finite()));
        assert!((lp[1] - (-(1.0f64 + (-1.0f64).exp()).ln()) as f32).abs() < 1e-6);
    }

    /// The analytic logit gradient of the policy loss equals finite differences.
    #[test]
    fn policy_gradient_matches_finite_differences() {
        let alpha = 0.3f64;
        let q = [1.0f64, -0.5, 2.0];
        let loss = |z: &[f32]| -> f64 {
            let (p, lp) = log_softmax_rows(z, 3);
            (0..3)
                .map(|k| p[k] as f64 * (alpha * lp[k] as f64 - q[k]))
                .sum()
        };
        let z = [0.2f32, -0.7, 0.4];
        let (p, lp) = log_softmax_rows(&z, 3);
        let f: Vec<f64> = (0..3).map(|k| alpha * lp[k] as f64 - q[k]).collect();
        let l_s: f64 = (0..3).map(|k| p[k] as f64 * f[k]).sum();
        for k in 0..3 {
            let g = p[k] as f64 * (f[k] - l_s);
            let mut zp = z;
            let mut zm = z;
            zp[k] += 1e-3;
            zm[k] -= 1e-3;
            let fd = (loss(&zp) - loss(&zm)) / 2e-3;
            assert!((fd - g).abs() < 1e-4, "{k}: {fd} vs {g}");
        }
    }
}
