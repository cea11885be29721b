//! Finite-horizon soft value iteration (causal and non-causal backward passes), the forward
//! pass that gives visitation frequencies, and exact expected returns.
//!
//! Conventions (all f64):
//!
//! - Horizon `H`: decisions at `t = 0..=H`, `V_{H+1} ≡ 0`. Policies are time-indexed,
//!   `π_t(a|s)` at index `(t * S + s) * A + a`.
//! - Temperature `α > 0` (1 by default): `V_t(s) = α logsumexp_a Q_t(s,a)/α` and
//!   `π_t(a|s) = exp((Q_t(s,a) − V_t(s))/α)`.
//! - **Causal** (Ziebart 2010, soft VI): `Q_t(s,a) = r(s,a) + γ Σ_{s'} P(s'|s,a) V_{t+1}(s')`
//!   — the expectation over the next state is *outside* the log. This policy maximises
//!   `E[Σ_t γ^t (r_t + α H(π_t(.|s_t)))]`.
//! - **Non-causal** (Ziebart 2008, a partition function over whole trajectories):
//!   `Q_t(s,a) = r(s,a) + α log Σ_{s'} P(s'|s,a) exp(γ V_{t+1}(s')/α)` — the expectation is
//!   *inside* the log, so the policy "peeks" at the dynamics' randomness (it is optimistic
//!   about slips). For `γ = 1, α = 1` this is exactly Ziebart's backward pass `Z_{s,a} = e^r
//!   Σ P Z_{s'}` in log space; for `γ < 1` it is the same recursion with the continuation
//!   value discounted, chosen so that with deterministic dynamics both passes coincide for
//!   every `γ` (the log of a single term is that term).
//! - Occupancy: `D_t(s)` is the probability of being in `s` at time `t` (`D_0 = p0`); the
//!   state visitation frequency is `D(s) = Σ_t γ^t D_t(s)` and the state-action one
//!   `D(s,a) = Σ_t γ^t D_t(s) π_t(a|s)`; both sum to `Σ_{t=0}^{H} γ^t`.

use super::mdp::TabularMdp;
use super::{invalid, Result};

/// A numerically stable `log Σ exp(x_i)`: `−∞` for an empty slice or all `−∞`, `+∞` if any
/// entry is `+∞`.
pub fn logsumexp(xs: &[f64]) -> f64 {
    let m = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        return m;
    }
    m + xs.iter().map(|&x| (x - m).exp()).sum::<f64>().ln()
}

/// Horizon, discount and temperature of the soft backward pass.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SoftConfig {
    /// `H`: the last decision step (there are `H + 1`).
    pub horizon: usize,
    /// `γ ∈ [0, 1]`.
    pub gamma: f64,
    /// `α > 0`, the entropy temperature.
    pub temperature: f64,
}

impl Default for SoftConfig {
    /// `H = 20, γ = 1, α = 1`.
    fn default() -> Self {
        Self {
            horizon: 20,
            gamma: 1.0,
            temperature: 1.0,
        }
    }
}

impl SoftConfig {
    /// Checks `H ≥ 1`, `γ ∈ [0, 1]`, `α > 0` finite.
    pub fn validate(&self) -> Result<()> {
        if self.horizon == 0 {
            return invalid("horizon must be at least 1");
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return invalid(format!("discount must be in [0, 1], got {}", self.gamma));
        }
        if !(self.temperature.is_finite() && self.temperature > 0.0) {
            return invalid(format!(
                "temperature must be positive, got {}",
                self.temperature
            ));
        }
        Ok(())
    }

    /// `Σ_{t=0}^{H} γ^t`, the total mass of a discounted occupancy.
    pub fn total_weight(&self) -> f64 {
        (0..=self.horizon).map(|t| self.gamma.powi(t as i32)).sum()
    }
}

/// Which backward pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Backward {
    /// Soft VI, expectation outside the log (maximum causal entropy).
    #[default]
    Causal,
    /// Ziebart 2008, expectation inside the log (trajectory-level partition function).
    NonCausal,
}

/// A time-indexed stochastic policy `π_t(a|s)` for `t = 0..=horizon`.
#[derive(Clone, Debug, PartialEq)]
pub struct Policy {
    /// `H`.
    pub horizon: usize,
    /// `S`.
    pub n_states: usize,
    /// `A`.
    pub n_actions: usize,
    /// `π_t(a|s)` at `(t * S + s) * A + a`.
    pub probs: Vec<f64>,
}

impl Policy {
    /// The row `π_t(.|s)`.
    pub fn row(&self, t: usize, s: usize) -> &[f64] {
        let i = (t * self.n_states + s) * self.n_actions;
        &self.probs[i..i + self.n_actions]
    }

    /// The largest `|π_t(a|s) − π'_t(a|s)|` over all entries.
    pub fn max_abs_diff(&self, other: &Policy) -> f64 {
        self.probs
            .iter()
            .zip(&other.probs)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max)
    }
}

/// The uniformly random policy.
pub fn uniform_policy(n_states: usize, n_actions: usize, horizon: usize) -> Policy {
    Policy {
        horizon,
        n_states,
        n_actions,
        probs: vec![1.0 / n_actions as f64; (horizon + 1) * n_states * n_actions],
    }
}

/// The result of a soft backward pass.
#[derive(Clone, Debug, PartialEq)]
pub struct SoftSolution {
    /// `Q_t(s,a)` at `(t * S + s) * A + a`, `t = 0..=H`.
    pub q: Vec<f64>,
    /// `V_t(s)` at `t * S + s`, `t = 0..=H`.
    pub v: Vec<f64>,
    /// `π_t(a|s) = exp((Q_t − V_t)/α)`.
    pub policy: Policy,
}

impl SoftSolution {
    /// `Σ_s p0(s) V_0(s)`: the soft value of the start (the log partition function for
    /// `α = 1`), whose gradient with respect to `r(s,a)` is the occupancy `D(s,a)`.
    pub fn start_value(&self, mdp: &TabularMdp) -> f64 {
        mdp.initial
            .iter()
            .zip(&self.v[..mdp.n_states])
            .map(|(p, v)| p * v)
            .sum()
    }
}

fn check_reward(mdp: &TabularMdp, reward: &[f64]) -> Result<()> {
    if reward.len() != mdp.n_states * mdp.n_actions {
        return invalid(format!(
            "reward table has {} entries, expected S*A = {}",
            reward.len(),
            mdp.n_states * mdp.n_actions
        ));
    }
    if !reward.iter().all(|r| r.is_finite()) {
        return invalid("reward table has a non-finite entry");
    }
    Ok(())
}

/// Soft value iteration on `reward` (`r[s * A + a]`) with the chosen backward pass.
pub fn soft_value_iteration(
    mdp: &TabularMdp,
    reward: &[f64],
    cfg: &SoftConfig,
    backward: Backward,
) -> Result<SoftSolution> {
    cfg.validate()?;
    check_reward(mdp, reward)?;
    let (ns, na, h) = (mdp.n_states, mdp.n_actions, cfg.horizon);
    let alpha = cfg.temperature;
    let mut q = vec![0.0; (h + 1) * ns * na];
    let mut v = vec![0.0; (h + 1) * ns];
    let mut probs = vec![0.0; (h + 1) * ns * na];
    let mut next_v = vec![0.0; ns]; // V_{H+1} = 0
    let mut terms = Vec::with_capacity(ns.max(na));
    for t in (0..=h).rev() {
        for s in 0..ns {
            let qrow = &mut q[(t * ns + s) * na..(t * ns + s + 1) * na];
            for (a, qa) in qrow.iter_mut().enumerate() {
                let p = mdp.next_dist(s, a);
                let cont = match backward {
                    Backward::Causal => p.iter().zip(&next_v).map(|(p, v)| p * v).sum::<f64>(),
                    Backward::NonCausal => {
                        terms.clear();
                        terms.extend(
                            p.iter()
                                .zip(&next_v)
                                .filter(|(p, _)| **p > 0.0)
                                .map(|(p, v)| p.ln() + cfg.gamma * v / alpha),
                        );
                        // α log Σ_{s'} P(s'|s,a) exp(γ V_{t+1}(s')/α), already discounted.
                        alpha * logsumexp(&terms)
                    }
                };
                *qa = reward[s * na + a]
                    + match backward {
                        Backward::Causal => cfg.gamma * cont,
                        Backward::NonCausal => cont,
                    };
            }
            terms.clear();
            terms.extend(qrow.iter().map(|x| x / alpha));
            let vs = alpha * logsumexp(&terms);
            v[t * ns + s] = vs;
            let prow = &mut probs[(t * ns + s) * na..(t * ns + s + 1) * na];
            for (pa, qa) in prow.iter_mut().zip(qrow.iter()) {
                *pa = ((qa - vs) / alpha).exp();
            }
            // Renormalise away the last ulp of rounding.
            let z: f64 = prow.iter().sum();
            prow.iter_mut().for_each(|x| *x /= z);
        }
        next_v.copy_from_slice(&v[t * ns..(t + 1) * ns]);
    }
    Ok(SoftSolution {
        q,
        v,
        policy: Policy {
            horizon: h,
            n_states: ns,
            n_actions: na,
            probs,
        },
    })
}

/// Ordinary finite-horizon value iteration (`V_t = max_a Q_t`): the optimal time-indexed
/// deterministic policy (ties to the lowest action index) and `V_0`.
pub fn hard_value_iteration(
    mdp: &TabularMdp,
    reward: &[f64],
    horizon: usize,
    gamma: f64,
) -> Result<(Policy, Vec<f64>)> {
    SoftConfig {
        horizon,
        gamma,
        temperature: 1.0,
    }
    .validate()?;
    check_reward(mdp, reward)?;
    let (ns, na) = (mdp.n_states, mdp.n_actions);
    let mut probs = vec![0.0; (horizon + 1) * ns * na];
    let mut next_v = vec![0.0; ns];
    let mut v = vec![0.0; ns];
    for t in (0..=horizon).rev() {
        for s in 0..ns {
            let mut best = (0, f64::NEG_INFINITY);
            for a in 0..na {
                let cont: f64 = mdp
                    .next_dist(s, a)
                    .iter()
                    .zip(&next_v)
                    .map(|(p, v)| p * v)
                    .sum();
                let qa = reward[s * na + a] + gamma * cont;
                if qa > best.1 {
                    best = (a, qa);
                }
            }
            v[s] = best.1;
            probs[(t * ns + s) * na + best.0] = 1.0;
        }
        next_v.copy_from_slice(&v);
    }
    Ok((
        Policy {
            horizon,
            n_states: ns,
            n_actions: na,
            probs,
        },
        v,
    ))
}

/// Visitation frequencies of a policy (the forward pass).
#[derive(Clone, Debug, PartialEq)]
pub struct Occupancy {
    /// `D_t(s)` (undiscounted marginals) at `t * S + s`, `t = 0..=H`; each `t` sums to 1.
    pub per_time: Vec<f64>,
    /// `D(s) = Σ_t γ^t D_t(s)`.
    pub state: Vec<f64>,
    /// `D(s,a) = Σ_t γ^t D_t(s) π_t(a|s)` at `s * A + a`.
    pub state_action: Vec<f64>,
}

/// The forward pass: `D_0 = p0`, `D_{t+1}(s') = Σ_{s,a} D_t(s) π_t(a|s) P(s'|s,a)`.
pub fn occupancy(mdp: &TabularMdp, policy: &Policy, gamma: f64) -> Occupancy {
    let (ns, na, h) = (mdp.n_states, mdp.n_actions, policy.horizon);
    let mut per_time = vec![0.0; (h + 1) * ns];
    let mut state = vec![0.0; ns];
    let mut state_action = vec![0.0; ns * na];
    per_time[..ns].copy_from_slice(&mdp.initial);
    let mut w = 1.0;
    for t in 0..=h {
        let (cur, rest) = per_time.split_at_mut((t + 1) * ns);
        let cur = &cur[t * ns..];
        for s in 0..ns {
            let ds = cur[s];
            state[s] += w * ds;
            if ds == 0.0 {
                continue;
            }
            for (a, pa) in policy.row(t, s).iter().enumerate() {
                let m = ds * pa;
                state_action[s * na + a] += w * m;
                if t < h && m != 0.0 {
                    for (nx, p) in rest[..ns].iter_mut().zip(mdp.next_dist(s, a)) {
                        *nx += m * p;
                    }
                }
            }
        }
        w *= gamma;
    }
    Occupancy {
        per_time,
        state,
        state_action,
    }
}

/// `J = Σ_{s,a} D(s,a) r(s,a) = E[Σ_t γ^t r(s_t,a_t)]`, exactly.
pub fn expected_return(occ: &Occupancy, reward: &[f64]) -> f64 {
    occ.state_action
        .iter()
        .zip(reward)
        .map(|(d, r)| d * r)
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_step_soft_vi_is_a_softmax() {
        // One state, two actions, H = 1: at the last step π = softmax(r/α), V = α logsumexp(r/α).
        let mdp = TabularMdp::new(1, 2, vec![1.0, 1.0], vec![1.0]).unwrap();
        let cfg = SoftConfig {
            horizon: 1,
            gamma: 1.0,
            temperature: 0.5,
        };
        let sol = soft_value_iteration(&mdp, &[1.0, 0.0], &cfg, Backward::Causal).unwrap();
        let p1 = 1.0 / (1.0 + (-2.0f64).exp());
        assert!((sol.policy.row(1, 0)[0] - p1).abs() < 1e-12);
        let v1 = 0.5 * ((2.0f64).exp() + 1.0).ln();
        assert!((sol.v[1] - v1).abs() < 1e-12);
        assert!(
            (sol.v[0] - 0.5 * ((2.0 * (1.0 + v1)).exp() + (2.0 * v1).exp()).ln()).abs() < 1e-12
        );
        let occ = occupancy(&mdp, &sol.policy, 1.0);
        assert!((occ.state[0] - 2.0).abs() < 1e-12);
    }
}
