//! Helpers for the crate's unit tests: random batches and fresh temporary directories.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};

use maxent_core::batch::{Batch, BatchSpec, Transition};
use maxent_core::rng::Rng;

/// `n` transitions with random contents (seeded), `obs_dim` and `act_dim` wide.
pub(crate) fn batch(seed: u64, n: usize, obs_dim: usize, act_dim: usize) -> Batch {
    let mut rng = Rng::seed(seed);
    let mut b = Batch::with_capacity(BatchSpec { obs_dim, act_dim }, n);
    for i in 0..n {
        b.push(&Transition {
            obs: rng.normal_vec_f32(obs_dim),
            action: rng.normal_vec_f32(act_dim),
            reward: rng.normal() as f32,
            next_obs: rng.normal_vec_f32(obs_dim),
            terminated: rng.below(2) == 0,
            truncated: rng.below(3) == 0,
            actor_id: rng.below(100) as u32,
            episode_id: rng.next_u64(),
            policy_version: i as u64,
        });
    }
    b
}

/// A directory under the system temp dir that does not exist yet, unique in this process:
/// `maxent-{kind}-unit-{tag}-{pid}-{n}`.
pub(crate) fn tmpdir(kind: &str, tag: &str) -> PathBuf {
    static N: AtomicU64 = AtomicU64::new(0);
    let d = std::env::temp_dir().join(format!(
        "maxent-{kind}-unit-{tag}-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_dir_all(&d);
    d
}
