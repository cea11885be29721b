//! maxent-launch: the processes launched together.
//!
//! | module | what it holds |
//! |---|---|
//! | [`up`] | `maxent up`: replay, learner, N actors (and inverse RL's reward learner) as supervised processes of the `maxent` binary on shared memory: restarts with backoff, progress, stop in waves |
//! | [`train`] | `maxent train`: every role in one process (the actor's collector, an in-process replay table, the SAC update) with a run directory |

pub mod train;
pub mod up;

use maxent_core::irl::adversarial::RewardNet;
use std::path::Path;

/// The frozen reward network of `--reward FILE` (reward transfer), checked to score `env`'s
/// (`obs_dim`, `act_dim`) transitions; the error names the flag and the file.
pub fn read_reward(
    path: &Path,
    env: &str,
    obs_dim: usize,
    act_dim: usize,
) -> Result<RewardNet, String> {
    let bad = |why: String| format!("--reward {}: {why}", path.display());
    let bytes = std::fs::read(path).map_err(|e| bad(e.to_string()))?;
    let (net, _) = RewardNet::from_bytes(&bytes).map_err(|e| bad(e.to_string()))?;
    if (net.obs_dim(), net.act_dim()) != (obs_dim, act_dim) {
        return Err(bad(format!(
            "a reward for ({}, {}) transitions, {env} has ({obs_dim}, {act_dim})",
            net.obs_dim(),
            net.act_dim(),
        )));
    }
    Ok(net)
}
