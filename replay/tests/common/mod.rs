//! Helpers shared by the replay crate's integration tests.

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// A fresh directory under `MAXENT_TEST_DIR` (else the system's temp dir), removed on drop.
pub struct TempDir(PathBuf);

impl TempDir {
    pub fn new(tag: &str) -> Self {
        static N: AtomicU64 = AtomicU64::new(0);
        let base = std::env::var_os("MAXENT_TEST_DIR")
            .map(PathBuf::from)
            .unwrap_or_else(std::env::temp_dir);
        let p = base.join(format!(
            "maxent-replay-{tag}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = fs::remove_dir_all(&p);
        fs::create_dir_all(&p).unwrap();
        Self(p)
    }

    pub fn path(&self) -> &Path {
        &self.0
    }

    #[allow(dead_code)] // not every test binary joins
    pub fn join(&self, p: &str) -> PathBuf {
        self.0.join(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

/// `n` Pendulum-shaped transitions whose first observation is `from`, `from + 1`, … (so a
/// table's contents show which were stored, and how often).
#[allow(dead_code)] // not every test crate that includes this module uses it
pub fn numbered(from: u64, n: usize) -> maxent_core::batch::Batch {
    use maxent_core::batch::{Batch, BatchSpec, Transition};
    let spec = BatchSpec {
        obs_dim: 3,
        act_dim: 1,
    };
    let mut b = Batch::with_capacity(spec, n);
    for i in 0..n {
        let x = (from + i as u64) as f32;
        b.push(&Transition {
            obs: vec![x, 0.0, 0.0],
            action: vec![0.0],
            reward: 1.0,
            next_obs: vec![x, 1.0, 0.0],
            terminated: false,
            truncated: false,
            actor_id: 0,
            episode_id: 0,
            policy_version: 0,
        });
    }
    b
}
