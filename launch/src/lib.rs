//! maxent-launch: the processes launched together.
//!
//! | module | what it holds |
//! |---|---|
//! | [`up`] | `maxent up`: replay, learner, N actors (and inverse RL's reward learner) as supervised processes of the `maxent` binary on shared memory: restarts with backoff, progress, stop in waves |
//! | [`train`] | `maxent train`: every role in one process (the actor's collector, an in-process replay table, the SAC update) with a run directory |

pub mod train;
pub mod up;
