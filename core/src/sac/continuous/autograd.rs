//! The same SAC update with every gradient from candle's autograd instead of the hand-written
//! backward passes ([`crate::nn::Mlp::backward`], [`super::squash::policy_loss_head_grad`]).
//!
//! It exists as evidence and as a yardstick: `maxent bench sac --autograd` times it beside the
//! hand-written update, and the tests check that both take an agent to the same weights. Both
//! draw the same ε from the caller's RNG in the same order, apply the same Adam steps, Polyak
//! averaging and non-finite guards; only the gradients are computed differently. The losses
//! are built as graphs over variables that are copies of the parameters (candle makes a
//! variable by copying a tensor), so each call copies the actor and both critics once; that
//! copy is part of what the benchmark times.

use super::super::{host, step_critics, Result, UpdateStats};
use super::ContinuousSac;
use crate::batch::Batch;
use crate::nn::{Activation, Mlp};
use crate::rng::Rng;
use candle_core::{Tensor, Var};

/// ½·log 2π, the Gaussian's constant per action dimension.
const HALF_LN_2PI: f64 = 0.918_938_533_204_672_7;

/// Variables holding copies of every parameter of `m`, in the order of [`Mlp::params`].
fn vars(m: &Mlp) -> Result<Vec<Var>> {
    Ok(m.params()
        .into_iter()
        .map(Var::from_tensor)
        .collect::<candle_core::Result<_>>()?)
}

/// `m`'s forward pass on `x` as a graph over `params` (w0, b0, w1, b1, …).
fn forward(m: &Mlp, params: &[&Tensor], x: &Tensor) -> Result<Tensor> {
    let layers = params.len() / 2;
    let mut h = x.clone();
    for l in 0..layers {
        h = h.matmul(params[2 * l])?.broadcast_add(params[2 * l + 1])?;
        if l + 1 < layers {
            h = match m.activation {
                Activation::Relu => h.relu()?,
                Activation::Tanh => h.tanh()?,
            };
        }
    }
    Ok(h)
}

/// `softplus(x) = max(x, 0) + ln(1 + e^(−|x|))`, finite for every x.
fn softplus(x: &Tensor) -> Result<Tensor> {
    Ok((x.relu()? + ((x.abs()?.neg()?.exp()? + 1.0)?.log()?))?)
}

/// The gradients of `loss` for `vars`, in their order.
fn grads_of(loss: &Tensor, vars: &[Var]) -> Result<Vec<Tensor>> {
    let store = loss.backward()?;
    vars.iter()
        .map(|v| {
            store.get(v).cloned().ok_or_else(|| {
                super::super::SacError::Config("autograd: a parameter got no gradient".into())
            })
        })
        .collect()
}

impl ContinuousSac {
    /// One SAC update on `batch`, the steps of [`ContinuousSac::update`] with the gradients
    /// from candle's autograd (see the module doc). Always on one thread.
    pub fn update_autograd(&mut self, batch: &Batch, rng: &mut Rng) -> Result<UpdateStats> {
        let n = batch.len();
        let ad = self.act_dim;
        let Some((obs, next_obs, act)) = self.batch_inputs(batch)? else {
            return Ok(UpdateStats::skipped("batch", self.temperature.alpha()));
        };
        let dev = self.device.clone();

        // 1–2. a ~ π(·|s) as a graph over the actor's variables; α from the same sample; the
        // soft target (no gradients: no backward pass to replace).
        let actor_vars = vars(&self.actor)?;
        let actor_params: Vec<&Tensor> = actor_vars.iter().map(|v| v.as_tensor()).collect();
        let head = forward(&self.actor, &actor_params, &obs)?;
        let next_head = host(&self.actor.forward(&next_obs)?)?;
        let p = match self.sample_and_target(&head, batch, &next_obs, &next_head, rng)? {
            Ok(p) => p,
            Err(skipped) => return Ok(skipped),
        };
        let alpha = p.alpha;

        // 3. Critics: ½·mean w·(Q_i − y)² each, one backward pass per critic.
        let x = self.critic_input(&obs, &act, n)?;
        let y_t = Tensor::from_slice(&p.y, (n, 1), &dev)?;
        let w = (!batch.weights.is_empty())
            .then(|| Tensor::from_slice(&batch.weights, (n, 1), &dev))
            .transpose()?;
        let mut losses = [0.0f64; 2];
        let mut q_values: [Vec<f32>; 2] = Default::default();
        let mut grads: [Vec<Tensor>; 2] = Default::default();
        for k in 0..2 {
            let qv = vars(&self.q[k])?;
            let params: Vec<&Tensor> = qv.iter().map(|v| v.as_tensor()).collect();
            let q = forward(&self.q[k], &params, &x)?;
            let sq = (&q - &y_t)?.sqr()?;
            let sq = match &w {
                Some(w) => (sq * w)?,
                None => sq,
            };
            let loss = (sq.mean_all()? * 0.5)?;
            losses[k] = loss.to_scalar::<f32>()? as f64;
            q_values[k] = host(&q)?;
            grads[k] = grads_of(&loss, &qv)?;
        }
        let critic_loss = losses[0] + losses[1];
        if !critic_loss.is_finite() {
            return Ok(self.skip(p, "critic loss"));
        }
        step_critics(&mut self.q, &mut self.q_opt, [&grads[0], &grads[1]], false)?;

        // 4. Policy: mean(α·log π − min_i Q_i) through the stepped critics, whose weights enter
        // as constants (no gradient is computed for them).
        let (lo, hi) = (self.cfg.log_std_min as f64, self.cfg.log_std_max as f64);
        let mu = head.narrow(1, 0, ad)?;
        let log_std = head.narrow(1, ad, ad)?.clamp(lo, hi)?;
        let eps = Tensor::from_slice(&p.pi.eps, (n, ad), &dev)?;
        let u = (&mu + (log_std.exp()? * &eps)?)?;
        let a = u.tanh()?;
        // log(1 − tanh² u) = 2·(log 2 − u − softplus(−2u)).
        let log_one_minus =
            ((((u.neg()? - softplus(&(&u * -2.0)?)?)? + std::f64::consts::LN_2)?) * 2.0)?;
        let per_dim = (((eps.sqr()? * -0.5)? - &log_std)? - log_one_minus)?;
        let log_pi = (per_dim.sum_keepdim(1)? - HALF_LN_2PI * ad as f64)?;
        let x_pi = Tensor::cat(&[&obs, &a], 1)?;
        let q_pi: Vec<Tensor> = self
            .q
            .iter()
            .map(|q| forward(q, &q.params(), &x_pi))
            .collect::<Result<_>>()?;
        let q_min = q_pi[0].minimum(&q_pi[1])?;
        let policy_loss = ((log_pi * alpha)? - q_min)?.mean_all()?;
        let actor_loss = policy_loss.to_scalar::<f32>()? as f64;
        if !actor_loss.is_finite() {
            return Ok(self.skip(p, "policy loss"));
        }
        let actor_grads = grads_of(&policy_loss, &actor_vars)?;
        self.actor_opt.step(self.actor.params_mut(), &actor_grads)?;

        // 5. Targets.
        self.finish(p, [&q_values[0], &q_values[1]], critic_loss, actor_loss)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::batch::{BatchSpec, Transition};
    use crate::sac::SacConfig;
    use candle_core::Device;

    fn agent(seed: u64, od: usize, ad: usize) -> ContinuousSac {
        let cfg = SacConfig {
            hidden: vec![32, 32],
            ..Default::default()
        };
        ContinuousSac::new(
            cfg,
            od,
            vec![-2.0; ad],
            vec![2.0; ad],
            &mut Rng::seed(seed),
            &Device::Cpu,
        )
        .unwrap()
    }

    fn batch(rng: &mut Rng, od: usize, ad: usize, n: usize, weighted: bool) -> Batch {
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
                action: (0..ad).map(|_| rng.uniform_in(-2.0, 2.0) as f32).collect(),
                reward: i as f32 / 8.0 - 1.0,
                next_obs: rng.normal_vec_f32(od),
                terminated: i % 7 == 0,
                truncated: false,
                actor_id: 0,
                episode_id: 0,
                policy_version: 0,
            });
        }
        if weighted {
            b.weights = (0..n).map(|i| 0.5 + (i % 3) as f32 * 0.25).collect();
        }
        b
    }

    /// Any tensor's values as f64 (the checkpoint holds some counters as integers).
    fn flat(t: &Tensor) -> Vec<f64> {
        let t = t.flatten_all().unwrap();
        t.to_dtype(candle_core::DType::F64)
            .unwrap()
            .to_vec1()
            .unwrap()
    }

    /// Two copies of one agent, one stepped by the hand-written update and one by autograd's, on
    /// the same batches with the same draws, end with the same weights (every actor, critic and
    /// target tensor, and the Adam moments) and report the same losses.
    fn same_weights_after_updates(od: usize, ad: usize, weighted: bool) {
        let (mut ours, mut theirs) = (agent(5, od, ad), agent(5, od, ad));
        let mut data = Rng::seed(9);
        let (mut r0, mut r1) = (Rng::seed(11), Rng::seed(11));
        for step in 0..12 {
            let b = batch(&mut data, od, ad, 64, weighted);
            let s0 = ours.update(&b, &mut r0).unwrap();
            let s1 = theirs.update_autograd(&b, &mut r1).unwrap();
            assert!(s0.skipped.is_none() && s1.skipped.is_none());
            for (what, x, y) in [
                ("critic loss", s0.critic_loss, s1.critic_loss),
                ("actor loss", s0.actor_loss, s1.actor_loss),
                ("alpha", s0.alpha, s1.alpha),
                ("q mean", s0.q_mean, s1.q_mean),
            ] {
                assert!(
                    (x - y).abs() <= 1e-4 * (1.0 + x.abs()),
                    "step {step}: {what} {x} vs {y}"
                );
            }
        }
        let (a, b) = (
            ours.named_tensors().unwrap(),
            theirs.named_tensors().unwrap(),
        );
        assert_eq!(a.len(), b.len());
        let mut compared = 0;
        for ((name, x), (name2, y)) in a.iter().zip(&b) {
            assert_eq!(name, name2);
            let (x, y) = (flat(x), flat(y));
            let scale = x.iter().map(|v| v.abs()).fold(0f64, f64::max).max(1e-3);
            let worst = x
                .iter()
                .zip(&y)
                .map(|(p, q)| (p - q).abs())
                .fold(0f64, f64::max);
            assert!(
                worst <= 2e-3 * scale,
                "{name}: largest difference {worst} (scale {scale})"
            );
            compared += 1;
        }
        assert!(compared >= 5 * 6, "every network's tensors compared");
        // The agents moved: the comparison is not of two untouched copies.
        let fresh = agent(5, od, ad).named_tensors().unwrap();
        let moved = flat(&a[0].1) != flat(&fresh[0].1);
        assert!(moved, "{} did not change", a[0].0);
    }

    #[test]
    fn autograd_and_hand_written_updates_reach_the_same_weights() {
        same_weights_after_updates(3, 1, false);
    }

    #[test]
    fn the_same_with_six_action_dims_and_importance_weights() {
        same_weights_after_updates(5, 6, true);
    }
}
