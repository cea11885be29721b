//! Tabular maximum-entropy inverse reinforcement learning.
//!
//! The exact algorithm on small MDPs, in f64 throughout:
//!
//! - [`mdp`]: tabular MDPs — gridworlds with slip probability and random MDPs.
//! - [`soft_vi`]: finite-horizon soft value iteration. Two backward passes: the *causal* one
//!   (Ziebart 2010, "soft VI": `Q_t = r + γ E[V_{t+1}]`, `V_t = α logsumexp_a Q_t/α`, the
//!   expectation outside the log) and the *non-causal* one (Ziebart 2008, a partition function
//!   over whole trajectories: `Q_t = r + α log E[exp(γ V_{t+1}/α)]`, the expectation inside
//!   the log). The forward pass gives state and state-action visitation frequencies of the
//!   time-indexed policy `π_t(a|s)`; expected returns follow exactly from them.
//! - [`features`]: feature matrices φ(s,a) and feature expectations.
//! - [`reward`]: reward models on features — linear `θ·φ` and a tiny tanh MLP (the crate's
//!   [`crate::nn::Mlp`], in f64).
//! - [`adversarial`]: the sample-based learner for continuous control — an AIRL-style
//!   discriminator whose logit `f(s,a)` is the reward, published to the SAC learner.
//! - [`learn`]: the learner. The gradient of the MaxEnt objective is expert feature expectations
//!   minus expected feature expectations (for any differentiable reward: `Σ (D_E − D_θ)
//!   ∂r/∂ψ`), followed by L-BFGS (default) or Adam; demos sampling and the metrics.
//!
//! Time indexing: a horizon `H` means `H + 1` decision steps `t = 0..=H` (states `s_0..s_H`),
//! so the undiscounted occupancy sums to `H + 1` and the discounted one to
//! `Σ_{t=0}^{H} γ^t = (1 − γ^{H+1}) / (1 − γ)`.

pub mod adversarial;
pub mod features;
pub mod learn;
pub mod mdp;
pub mod reward;
pub mod soft_vi;

pub use features::Features;
pub use learn::{
    empirical_occupancy, evaluate, learn_reward, pearson, sample_demos, Demo, LearnConfig,
    LearnResult, Metrics, Optimizer,
};
pub use mdp::TabularMdp;
pub use reward::{LinearReward, MlpReward, RewardModel};
pub use soft_vi::{
    expected_return, hard_value_iteration, logsumexp, occupancy, soft_value_iteration,
    uniform_policy, Backward, Occupancy, Policy, SoftConfig, SoftSolution,
};

/// What can be wrong with an IRL problem's input.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum IrlError {
    /// A parameter is outside its valid range; the message says which and why.
    #[error("invalid IRL parameter: {0}")]
    Invalid(String),
    /// A tensor operation of the optimizer failed (not expected on the CPU).
    #[error("IRL tensor operation: {0}")]
    Tensor(String),
}

impl From<candle_core::Error> for IrlError {
    fn from(e: candle_core::Error) -> Self {
        IrlError::Tensor(e.to_string())
    }
}

/// Shorthand for results with [`IrlError`].
pub type Result<T> = std::result::Result<T, IrlError>;

pub(crate) fn invalid<T>(msg: impl Into<String>) -> Result<T> {
    Err(IrlError::Invalid(msg.into()))
}
