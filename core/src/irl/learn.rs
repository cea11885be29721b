//! MaxEnt IRL by gradient-based optimisation, demo sampling, and the evaluation metrics.
//!
//! # Objective
//!
//! The learner minimises the dual of the maximum-causal-entropy problem (Ziebart 2010):
//!
//! `f(ψ) = Σ_s p0(s) V_0^ψ(s) − Σ_{s,a} D_E(s,a) r_ψ(s,a) + (λ/2)‖ψ‖²`
//!
//! where `V_0^ψ` is the causal soft value of `r_ψ` ([`super::soft_vi`]). Its gradient is
//! `Σ_{s,a} (D_ψ(s,a) − D_E(s,a)) ∂r_ψ(s,a)/∂ψ + λψ` — expected minus expert feature
//! expectations for a linear reward, so the descent step is "expert features minus expected
//! features" gradient *ascent* on the likelihood. For a linear reward `f` is convex, which is
//! what makes L-BFGS with a backtracking (Armijo) line search on `f` safe and fast; Adam on the
//! same gradient is the alternative (and the natural one for an MLP). `λ = 0` by default.
//!
//! # Identifiability
//!
//! With state-only rewards and a finite horizon, adding a constant `c` to every state's reward
//! adds `c Σ_t γ^t` to every trajectory's return and changes no policy, so the reward is at
//! best identified up to that shift (generically exactly that: the map θ ↦ D_θ has rank
//! `S − 1`, since `Σ_s D(s)` is fixed). The Pearson correlation is shift- and
//! scale-invariant, so it measures precisely the identifiable part.
//!
//! # Metrics ([`evaluate`])
//!
//! All returns are exact (forward passes) under the **true** reward, horizon `H`, discount γ:
//!
//! - *expert*: the soft-optimal (causal soft VI) policy for the true reward with the same
//!   temperature — the policy the demos are sampled from;
//! - *learned*: the soft-optimal policy for the learned reward, same temperature;
//! - *random*: the uniform policy.
//! - `normalized_return = (J(learned) − J(random)) / (J(expert) − J(random))` (1 = as good as
//!   the expert; it may exceed 1 slightly since the expert trades return for entropy);
//! - `evd = J(expert) − J(learned)` (expected value difference with soft-optimal policies);
//!   `evd_optimal` is the classic version with hard-optimal policies for the true and the
//!   learned reward (Levine et al. 2011);
//! - `visitation_gap_inf = max_s |D_E(s) − D_ψ(s)|`, `feature_gap_inf = ‖μ_E − μ_ψ‖∞`;
//! - `pearson`: correlation of the true and learned reward tables over all `(s,a)` (for
//!   state rewards, the same as over states).

use super::features::Features;
use super::mdp::TabularMdp;
use super::reward::RewardModel;
use super::soft_vi::{
    expected_return, hard_value_iteration, occupancy, soft_value_iteration, uniform_policy,
    Backward, Policy, SoftConfig,
};
use super::{invalid, Result};
use crate::nn::{Adam, AdamConfig};
use crate::rng::Rng;
use candle_core::{Device, Tensor};

/// One demonstration: `s_0..s_H` and `a_0..a_H`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Demo {
    /// States at `t = 0..=H`.
    pub states: Vec<usize>,
    /// Actions at `t = 0..=H`.
    pub actions: Vec<usize>,
}

fn categorical(probs: &[f64], rng: &mut Rng) -> usize {
    let u = rng.uniform();
    let mut acc = 0.0;
    let mut last = 0;
    for (i, &p) in probs.iter().enumerate() {
        if p > 0.0 {
            acc += p;
            last = i;
            if u < acc {
                return i;
            }
        }
    }
    last
}

/// `n` trajectories of the time-indexed `policy` on `mdp`: `s_0 ~ p0`, `a_t ~ π_t(.|s_t)`,
/// `s_{t+1} ~ P(.|s_t, a_t)` (so the slip of a gridworld is sampled too).
pub fn sample_demos(mdp: &TabularMdp, policy: &Policy, n: usize, rng: &mut Rng) -> Vec<Demo> {
    (0..n)
        .map(|_| {
            let mut s = categorical(&mdp.initial, rng);
            let mut d = Demo {
                states: Vec::with_capacity(policy.horizon + 1),
                actions: Vec::with_capacity(policy.horizon + 1),
            };
            for t in 0..=policy.horizon {
                let a = categorical(policy.row(t, s), rng);
                d.states.push(s);
                d.actions.push(a);
                if t < policy.horizon {
                    s = categorical(mdp.next_dist(s, a), rng);
                }
            }
            d
        })
        .collect()
}

/// The empirical state-action visitation frequency `D̂(s,a) = (1/N) Σ_demos Σ_t γ^t
/// 1[s_t = s, a_t = a]`, the sampled stand-in for the expert occupancy.
pub fn empirical_occupancy(mdp: &TabularMdp, demos: &[Demo], gamma: f64) -> Result<Vec<f64>> {
    if demos.is_empty() {
        return invalid("need at least one demonstration");
    }
    let mut d = vec![0.0; mdp.n_states * mdp.n_actions];
    let w = 1.0 / demos.len() as f64;
    for demo in demos {
        let mut g = 1.0;
        for (&s, &a) in demo.states.iter().zip(&demo.actions) {
            if s >= mdp.n_states || a >= mdp.n_actions {
                return invalid(format!("demo has state {s} or action {a} out of range"));
            }
            d[s * mdp.n_actions + a] += w * g;
            g *= gamma;
        }
    }
    Ok(d)
}

/// The optimiser of [`learn_reward`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Optimizer {
    /// L-BFGS with `memory` correction pairs and an Armijo backtracking line search on the
    /// dual objective (the default, memory 10).
    Lbfgs {
        /// Number of stored (s, y) pairs.
        memory: usize,
    },
    /// Adam (the crate's [`crate::nn::Adam`] on f64 parameters: β1 = 0.9, β2 = 0.999,
    /// ε = 1e-8, no weight decay) with a fixed learning rate.
    Adam {
        /// Step size.
        lr: f64,
    },
}

impl Default for Optimizer {
    fn default() -> Self {
        Optimizer::Lbfgs { memory: 10 }
    }
}

/// Every knob of [`learn_reward`], with its default.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LearnConfig {
    /// Horizon, discount, temperature of the causal soft VI (default H = 20, γ = 1, α = 1).
    pub soft: SoftConfig,
    /// Iteration cap (default 1000).
    pub max_iters: usize,
    /// Stop when `visitation_gap_inf < tol` (default 1e-4).
    pub tol: f64,
    /// L2 weight λ on the parameters (default 0: no regularisation).
    pub l2: f64,
    /// Default L-BFGS(10).
    pub optimizer: Optimizer,
}

impl Default for LearnConfig {
    fn default() -> Self {
        Self {
            soft: SoftConfig::default(),
            max_iters: 1000,
            tol: 1e-4,
            l2: 0.0,
            optimizer: Optimizer::default(),
        }
    }
}

/// What [`learn_reward`] reached.
#[derive(Clone, Debug, PartialEq)]
pub struct LearnResult {
    /// Optimiser iterations taken (an L-BFGS iteration may evaluate several points).
    pub iterations: usize,
    /// Objective/gradient evaluations (one soft VI + one forward pass each).
    pub evaluations: usize,
    /// Whether `visitation_gap_inf < tol` was reached.
    pub converged: bool,
    /// `max_s |D_E(s) − D_ψ(s)|` at the end.
    pub visitation_gap_inf: f64,
    /// `‖μ_E − μ_ψ‖∞` at the end.
    pub feature_gap_inf: f64,
    /// The dual objective `f(ψ)` at the end.
    pub objective: f64,
}

struct Eval {
    f: f64,
    g: Vec<f64>,
    gap: f64,
    feat_gap: f64,
}

fn state_marginal(sa: &[f64], na: usize) -> Vec<f64> {
    sa.chunks(na).map(|c| c.iter().sum()).collect()
}

fn inf_dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Learns `model`'s parameters so that its soft-optimal policy's state-action visitation
/// matches `expert_sa` (`D_E(s,a)`, exact or [`empirical_occupancy`]). `progress(iteration,
/// visitation_gap_inf, objective)` is called after every iteration (and once at 0).
pub fn learn_reward(
    mdp: &TabularMdp,
    features: &Features,
    expert_sa: &[f64],
    model: &mut dyn RewardModel,
    cfg: &LearnConfig,
    progress: &mut dyn FnMut(usize, f64, f64),
) -> Result<LearnResult> {
    cfg.soft.validate()?;
    let rows = mdp.n_states * mdp.n_actions;
    if features.rows != rows {
        return invalid(format!(
            "features have {} rows, the MDP has S*A = {rows}",
            features.rows
        ));
    }
    if expert_sa.len() != rows || !expert_sa.iter().all(|d| d.is_finite() && *d >= 0.0) {
        return invalid("expert occupancy must be S*A non-negative finite values");
    }
    let non_negative = |x: f64| x.is_finite() && x >= 0.0;
    if !non_negative(cfg.l2) || !non_negative(cfg.tol) {
        return invalid("l2 and tol must be non-negative");
    }
    let na = mdp.n_actions;
    let expert_s = state_marginal(expert_sa, na);
    let mu_e = features.expectation(expert_sa);
    let mut evaluations = 0usize;
    let mut eval = |model: &mut dyn RewardModel, x: &[f64]| -> Result<Eval> {
        evaluations += 1;
        model.set_params(x);
        let r = model.rewards(features);
        if !r.iter().all(|v| v.is_finite()) {
            return invalid("the learned reward became non-finite");
        }
        let sol = soft_value_iteration(mdp, &r, &cfg.soft, Backward::Causal)?;
        let occ = occupancy(mdp, &sol.policy, cfg.soft.gamma);
        let diff: Vec<f64> = occ
            .state_action
            .iter()
            .zip(expert_sa)
            .map(|(d, e)| d - e)
            .collect();
        let mut g = model.vjp(features, &diff);
        for (gi, xi) in g.iter_mut().zip(x) {
            *gi += cfg.l2 * xi;
        }
        let f = sol.start_value(mdp) - dot(expert_sa, &r) + 0.5 * cfg.l2 * dot(x, x);
        let mu = features.expectation(&occ.state_action);
        Ok(Eval {
            f,
            g,
            gap: inf_dist(&expert_s, &occ.state),
            feat_gap: inf_dist(&mu_e, &mu),
        })
    };

    let mut x = model.params().to_vec();
    let mut cur = eval(model, &x)?;
    progress(0, cur.gap, cur.f);
    let mut iterations = 0;
    match cfg.optimizer {
        Optimizer::Lbfgs { memory } => {
            let memory = memory.max(1);
            let mut hist: Vec<(Vec<f64>, Vec<f64>, f64)> = Vec::new(); // (s, y, 1/(y·s))
            while iterations < cfg.max_iters && cur.gap >= cfg.tol {
                // Two-loop recursion: d = −H g.
                let mut q = cur.g.clone();
                let mut alphas = Vec::with_capacity(hist.len());
                for (s, y, rho) in hist.iter().rev() {
                    let a = rho * dot(s, &q);
                    q.iter_mut().zip(y).for_each(|(qi, yi)| *qi -= a * yi);
                    alphas.push(a);
                }
                let gamma0 = hist
                    .last()
                    .map(|(s, y, _)| dot(s, y) / dot(y, y))
                    .unwrap_or_else(|| 1.0 / cur.g.iter().map(|v| v.abs()).fold(1.0, f64::max));
                q.iter_mut().for_each(|v| *v *= gamma0);
                for ((s, y, rho), a) in hist.iter().zip(alphas.iter().rev()) {
                    let b = rho * dot(y, &q);
                    q.iter_mut().zip(s).for_each(|(qi, si)| *qi += (a - b) * si);
                }
                let mut d: Vec<f64> = q.iter().map(|v| -v).collect();
                let mut slope = dot(&d, &cur.g);
                // Not a descent direction (or NaN): restart from steepest descent.
                if slope.is_nan() || slope >= 0.0 {
                    hist.clear();
                    let sc = 1.0 / cur.g.iter().map(|v| v.abs()).fold(1.0, f64::max);
                    d = cur.g.iter().map(|v| -sc * v).collect();
                    slope = dot(&d, &cur.g);
                }
                // Armijo backtracking; a tolerance of a few ulps of |f| lets the last steps
                // through where f is flat to rounding.
                let slack = 1e-13 * cur.f.abs().max(1.0);
                let mut t = 1.0;
                let mut accepted = None;
                for _ in 0..50 {
                    let xn: Vec<f64> = x.iter().zip(&d).map(|(xi, di)| xi + t * di).collect();
                    if let Ok(e) = eval(model, &xn) {
                        if e.f <= cur.f + 1e-4 * t * slope + slack {
                            accepted = Some((xn, e));
                            break;
                        }
                    }
                    t *= 0.5;
                }
                iterations += 1;
                let Some((xn, e)) = accepted else {
                    if hist.is_empty() {
                        break; // no descent possible even along −g: stalled at rounding level
                    }
                    hist.clear();
                    continue;
                };
                let s: Vec<f64> = xn.iter().zip(&x).map(|(a, b)| a - b).collect();
                let y: Vec<f64> = e.g.iter().zip(&cur.g).map(|(a, b)| a - b).collect();
                let sy = dot(&s, &y);
                if sy > 1e-16 {
                    if hist.len() == memory {
                        hist.remove(0);
                    }
                    hist.push((s, y, 1.0 / sy));
                }
                x = xn;
                cur = e;
                progress(iterations, cur.gap, cur.f);
            }
        }
        Optimizer::Adam { lr } => {
            if !(lr.is_finite() && lr > 0.0) {
                return invalid(format!("Adam learning rate must be positive, got {lr}"));
            }
            let adam = AdamConfig {
                lr,
                ..AdamConfig::default()
            };
            let dev = &Device::Cpu;
            let mut params = Tensor::from_slice(&x, x.len(), dev)?;
            let mut opt = Adam::new(adam, &[&params])?;
            while iterations < cfg.max_iters && cur.gap >= cfg.tol {
                iterations += 1;
                let g = Tensor::from_slice(&cur.g, x.len(), dev)?;
                opt.step(vec![&mut params], &[g])?;
                x = params.to_vec1::<f64>()?;
                cur = eval(model, &x)?;
                progress(iterations, cur.gap, cur.f);
            }
        }
    }
    model.set_params(&x);
    Ok(LearnResult {
        iterations,
        evaluations,
        converged: cur.gap < cfg.tol,
        visitation_gap_inf: cur.gap,
        feature_gap_inf: cur.feat_gap,
        objective: cur.f,
    })
}

/// The Pearson correlation of two equally long samples; 0 when either is constant.
pub fn pearson(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len().min(y.len());
    if n == 0 {
        return 0.0;
    }
    let mx = x[..n].iter().sum::<f64>() / n as f64;
    let my = y[..n].iter().sum::<f64>() / n as f64;
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x[..n].iter().zip(&y[..n]) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    if sxx <= 0.0 || syy <= 0.0 {
        return 0.0;
    }
    sxy / (sxx * syy).sqrt()
}

/// The evaluation of a learned reward (definitions in the module doc).
#[derive(Clone, Debug, PartialEq)]
pub struct Metrics {
    /// `max_s |D_E(s) − D_learned(s)|`.
    pub visitation_gap_inf: f64,
    /// `‖μ_E − μ_learned‖∞`.
    pub feature_gap_inf: f64,
    /// Pearson correlation of true and learned reward tables.
    pub pearson: f64,
    /// `(J(learned) − J(random)) / (J(expert) − J(random))`, soft-optimal expert.
    pub normalized_return: f64,
    /// `J(expert) − J(learned)`, soft-optimal policies, same temperature.
    pub evd: f64,
    /// `J(π*_true) − J(π*_learned)` with hard-optimal policies.
    pub evd_optimal: f64,
    /// True return of the soft-optimal expert.
    pub j_expert: f64,
    /// True return of the soft-optimal policy for the learned reward.
    pub j_learned: f64,
    /// True return of the uniform policy.
    pub j_random: f64,
    /// True return of the hard-optimal policy for the true reward.
    pub j_optimal: f64,
}

/// Evaluates `learned_reward` against `true_reward` (both `r[s * A + a]`) on `mdp`;
/// `features` give the feature gap; `expert_sa` is the occupancy the learner was fitted to (exact or sampled).
pub fn evaluate(
    mdp: &TabularMdp,
    features: &Features,
    soft: &SoftConfig,
    true_reward: &[f64],
    learned_reward: &[f64],
    expert_sa: &[f64],
) -> Result<Metrics> {
    let g = soft.gamma;
    let expert = soft_value_iteration(mdp, true_reward, soft, Backward::Causal)?;
    let learned = soft_value_iteration(mdp, learned_reward, soft, Backward::Causal)?;
    let occ_e = occupancy(mdp, &expert.policy, g);
    let occ_l = occupancy(mdp, &learned.policy, g);
    let occ_r = occupancy(
        mdp,
        &uniform_policy(mdp.n_states, mdp.n_actions, soft.horizon),
        g,
    );
    let (opt_t, _) = hard_value_iteration(mdp, true_reward, soft.horizon, g)?;
    let (opt_l, _) = hard_value_iteration(mdp, learned_reward, soft.horizon, g)?;
    let j_expert = expected_return(&occ_e, true_reward);
    let j_learned = expected_return(&occ_l, true_reward);
    let j_random = expected_return(&occ_r, true_reward);
    let j_optimal = expected_return(&occupancy(mdp, &opt_t, g), true_reward);
    let j_opt_l = expected_return(&occupancy(mdp, &opt_l, g), true_reward);
    if expert_sa.len() != mdp.n_states * mdp.n_actions {
        return invalid("expert occupancy must have S*A entries");
    }
    let na = mdp.n_actions;
    let features_gap = inf_dist(
        &features.expectation(expert_sa),
        &features.expectation(&occ_l.state_action),
    );
    Ok(Metrics {
        visitation_gap_inf: inf_dist(&state_marginal(expert_sa, na), &occ_l.state),
        feature_gap_inf: features_gap,
        pearson: pearson(true_reward, learned_reward),
        normalized_return: (j_learned - j_random) / (j_expert - j_random),
        evd: j_expert - j_learned,
        evd_optimal: j_optimal - j_opt_l,
        j_expert,
        j_learned,
        j_random,
        j_optimal,
    })
}
