//! maxent-core: the RL library of maxent, with no I/O beyond checkpoint files.
//!
//! | module | what it holds |
//! |---|---|
//! | [`rng`] | the seeded xoshiro256++ every random draw comes from |
//! | [`space`] | observation and action spaces (a box, or n discrete actions) |
//! | [`batch`] | transitions as structure-of-arrays batches |
//! | [`env`](mod@env) | the [`env::Env`] trait and the built-in environments (Pendulum-v1, MountainCarContinuous-v0, CartPole-v1) |
//! | [`nn`] | the one MLP (hand-written backward on candle matmuls) and the one Adam |
//! | [`sac`] | Soft Actor-Critic: config, squashed-Gaussian head, continuous and discrete updates, checkpoints |
//! | [`explore`] | ε-greedy schedules, Ape-X ε, UCB1, Thompson, sliding-window UCB, bandit testbeds, the `--explore` spec grammar |
//! | [`irl`] | maximum-entropy inverse RL: tabular (Ziebart, causal) and the AIRL discriminator |
//! | [`demos`] | expert demonstrations in a documented safetensors layout |
//! | [`limits`] | bounds on the sizes that blobs from outside declare, checked before allocating |

pub mod batch;
pub mod demos;
pub mod env;
pub mod explore;
pub mod irl;
pub mod limits;
pub mod nn;
pub mod rng;
pub mod sac;
pub mod space;

/// A value, or a combination of settings, that is not allowed; the message says which and why.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct Invalid(pub String);
