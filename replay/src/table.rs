//! A replay table: a fixed-capacity ring of transitions with FIFO eviction and uniform sampling.
//!
//! Storage is structure-of-arrays, preallocated at creation, so inserting and sampling never
//! allocate per transition. The same table backs the in-process replay of `maxent train` and the
//! replay service.

use maxent_core::batch::{Batch, BatchSpec};
use maxent_core::rng::Rng;

/// Errors from inserting into or sampling from a table.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TableError {
    #[error("table {table:?} holds dims {want:?}, batch has {got:?}")]
    Dims {
        table: String,
        want: BatchSpec,
        got: BatchSpec,
    },
    #[error("invalid batch: {0}")]
    Invalid(String),
    #[error("table {table:?} holds {size} transitions, cannot sample from it")]
    Empty { table: String, size: usize },
}

/// A named FIFO ring of transitions.
#[derive(Debug)]
pub struct Table {
    name: String,
    spec: BatchSpec,
    capacity: usize,
    /// `capacity` rows, of which `len` are filled; `next` is where the next insert goes.
    data: Batch,
    next: usize,
    len: usize,
    inserted: u64,
    sampled: u64,
}

impl Table {
    /// An empty table for transitions of `spec` holding at most `capacity` of them.
    pub fn new(name: impl Into<String>, spec: BatchSpec, capacity: usize) -> Self {
        assert!(capacity > 0, "table capacity must be positive");
        let mut data = Batch::with_capacity(spec, capacity);
        let (o, a) = (spec.obs_dim, spec.act_dim);
        data.obs.resize(capacity * o, 0.0);
        data.action.resize(capacity * a, 0.0);
        data.reward.resize(capacity, 0.0);
        data.next_obs.resize(capacity * o, 0.0);
        data.terminated.resize(capacity, false);
        data.truncated.resize(capacity, false);
        data.actor_id.resize(capacity, 0);
        data.episode_id.resize(capacity, 0);
        data.policy_version.resize(capacity, 0);
        Self {
            name: name.into(),
            spec,
            capacity,
            data,
            next: 0,
            len: 0,
            inserted: 0,
            sampled: 0,
        }
    }

    pub fn name(&self) -> &str {
        &self.name
    }
    pub fn spec(&self) -> BatchSpec {
        self.spec
    }
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    /// Transitions held now.
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// Transitions inserted since creation (evicted ones included).
    pub fn inserted(&self) -> u64 {
        self.inserted
    }
    /// Transitions sampled since creation.
    pub fn sampled(&self) -> u64 {
        self.sampled
    }

    /// Inserts every transition of `batch`, evicting the oldest when full. All or nothing.
    pub fn insert(&mut self, batch: &Batch) -> Result<(), TableError> {
        if batch.spec() != self.spec {
            return Err(TableError::Dims {
                table: self.name.clone(),
                want: self.spec,
                got: batch.spec(),
            });
        }
        batch.validate().map_err(TableError::Invalid)?;
        let (o, a) = (self.spec.obs_dim, self.spec.act_dim);
        for i in 0..batch.len() {
            let j = self.next;
            let d = &mut self.data;
            d.obs[j * o..(j + 1) * o].copy_from_slice(&batch.obs[i * o..(i + 1) * o]);
            d.action[j * a..(j + 1) * a].copy_from_slice(&batch.action[i * a..(i + 1) * a]);
            d.reward[j] = batch.reward[i];
            d.next_obs[j * o..(j + 1) * o].copy_from_slice(&batch.next_obs[i * o..(i + 1) * o]);
            d.terminated[j] = batch.terminated[i];
            d.truncated[j] = batch.truncated[i];
            d.actor_id[j] = batch.actor_id[i];
            d.episode_id[j] = batch.episode_id[i];
            d.policy_version[j] = batch.policy_version[i];
            self.next = (j + 1) % self.capacity;
            self.len = (self.len + 1).min(self.capacity);
        }
        self.inserted += batch.len() as u64;
        Ok(())
    }

    /// Appends `n` transitions drawn uniformly with replacement to `out` (cleared first).
    pub fn sample_uniform(
        &mut self,
        n: usize,
        rng: &mut Rng,
        out: &mut Batch,
    ) -> Result<(), TableError> {
        if self.len == 0 {
            return Err(TableError::Empty {
                table: self.name.clone(),
                size: 0,
            });
        }
        if out.spec() != self.spec {
            *out = Batch::with_capacity(self.spec, n);
        }
        out.clear();
        let (o, a) = (self.spec.obs_dim, self.spec.act_dim);
        let d = &self.data;
        for _ in 0..n {
            let j = rng.below(self.len);
            out.obs.extend_from_slice(&d.obs[j * o..(j + 1) * o]);
            out.action.extend_from_slice(&d.action[j * a..(j + 1) * a]);
            out.reward.push(d.reward[j]);
            out.next_obs
                .extend_from_slice(&d.next_obs[j * o..(j + 1) * o]);
            out.terminated.push(d.terminated[j]);
            out.truncated.push(d.truncated[j]);
            out.actor_id.push(d.actor_id[j]);
            out.episode_id.push(d.episode_id[j]);
            out.policy_version.push(d.policy_version[j]);
        }
        self.sampled += n as u64;
        Ok(())
    }

    /// The held transitions, oldest first, as one batch (for snapshots).
    pub fn contents(&self) -> Batch {
        let mut out = Batch::with_capacity(self.spec, self.len);
        let start = if self.len < self.capacity {
            0
        } else {
            self.next
        };
        for k in 0..self.len {
            out.push(&self.data.get((start + k) % self.capacity));
        }
        out
    }

    /// Restores counters after re-inserting contents from a snapshot.
    pub fn set_counters(&mut self, inserted: u64, sampled: u64) {
        self.inserted = inserted;
        self.sampled = sampled;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use maxent_core::batch::Transition;

    fn batch(from: usize, n: usize) -> Batch {
        let mut b = Batch::with_capacity(
            BatchSpec {
                obs_dim: 2,
                act_dim: 1,
            },
            n,
        );
        for i in from..from + n {
            b.push(&Transition {
                obs: vec![i as f32, 0.0],
                action: vec![1.0],
                reward: i as f32,
                next_obs: vec![i as f32 + 1.0, 0.0],
                terminated: false,
                truncated: false,
                actor_id: 0,
                episode_id: 0,
                policy_version: 0,
            });
        }
        b
    }

    #[test]
    fn evicts_oldest_first() {
        let mut t = Table::new(
            "t",
            BatchSpec {
                obs_dim: 2,
                act_dim: 1,
            },
            5,
        );
        t.insert(&batch(0, 3)).unwrap();
        t.insert(&batch(3, 4)).unwrap();
        assert_eq!(t.len(), 5);
        assert_eq!(t.inserted(), 7);
        let c = t.contents();
        assert_eq!(c.reward, vec![2.0, 3.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn samples_only_held_rows_and_counts() {
        let mut t = Table::new(
            "t",
            BatchSpec {
                obs_dim: 2,
                act_dim: 1,
            },
            4,
        );
        t.insert(&batch(10, 6)).unwrap();
        let mut out = Batch::default();
        let mut rng = Rng::seed(0);
        t.sample_uniform(1000, &mut rng, &mut out).unwrap();
        assert_eq!(out.len(), 1000);
        assert!(out.reward.iter().all(|r| (12.0..=15.0).contains(r)));
        for r in 12..=15 {
            assert!(out.reward.contains(&(r as f32)));
        }
        assert_eq!(t.sampled(), 1000);
    }

    #[test]
    fn rejects_wrong_dims_and_nan_atomically() {
        let mut t = Table::new(
            "t",
            BatchSpec {
                obs_dim: 3,
                act_dim: 1,
            },
            4,
        );
        assert!(matches!(
            t.insert(&batch(0, 1)),
            Err(TableError::Dims { .. })
        ));
        let mut t = Table::new(
            "t",
            BatchSpec {
                obs_dim: 2,
                act_dim: 1,
            },
            4,
        );
        let mut b = batch(0, 2);
        b.reward[1] = f32::NAN;
        assert!(matches!(t.insert(&b), Err(TableError::Invalid(_))));
        assert_eq!(t.len(), 0);
        let mut out = Batch::default();
        assert!(t.sample_uniform(1, &mut Rng::seed(0), &mut out).is_err());
    }
}
