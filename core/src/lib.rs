//! maxent-core: the RL library of maxent, with no I/O beyond checkpoint files.
//!
//! Spaces, transitions and batches, the [`env::Env`] trait and the built-in environments, the
//! networks and the SAC update, exploration strategies and bandits.

pub mod batch;
pub mod demos;
pub mod env;
pub mod explore;
pub mod irl;
pub mod nn;
pub mod rng;
pub mod sac;
pub mod space;
