//! What the inserted transitions say about the actors: the training episodes that ended in
//! them (return and length, as SB3's `rollout/ep_rew_mean` reports them) and how stale the
//! acting policy was when they were inserted. Kept beside each table, in memory only: these are
//! statistics, recomputed from the inserts after a restart, not data.
//!
//! An episode is identified by `(actor_id, episode_id)`; its return is the sum of the rewards
//! inserted for it, so with inverse RL's hidden rewards (actors insert 0) it reads 0.

use maxent_core::batch::Batch;
use std::collections::{HashMap, VecDeque};

/// Finished episodes averaged over (SB3 uses the last 100).
pub const EPISODE_WINDOW: usize = 100;
/// Inserted transitions the policy lag is averaged over.
pub const LAG_WINDOW: usize = 1000;
/// Open episodes tracked at most; past it the oldest is forgotten (an actor that died
/// mid-episode never ends its episode).
pub const MAX_OPEN: usize = 4096;

/// A summary of [`InsertStats`].
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct InsertSummary {
    /// Episodes that ended in inserted transitions.
    pub episodes: u64,
    /// Mean return and length of the last [`EPISODE_WINDOW`] of them (0 when none).
    pub episode_return_mean: f64,
    pub episode_length_mean: f64,
    /// The newest policy version seen in any insert minus the version that acted, averaged
    /// over the last [`LAG_WINDOW`] inserted transitions: how many updates old the acting
    /// policy was at insert time (to the resolution of the learner's publish interval).
    pub policy_lag_mean: f64,
}

/// Running episode and policy-lag statistics of one table's inserts.
#[derive(Debug, Default)]
pub struct InsertStats {
    /// `(actor_id, episode_id)` → (return so far, length so far, order of first sight).
    open: HashMap<(u32, u64), (f64, u64, u64)>,
    seen: u64,
    finished: VecDeque<(f64, u64)>,
    episodes: u64,
    newest_version: u64,
    lags: VecDeque<u64>,
    lag_sum: u64,
}

impl InsertStats {
    /// Accounts for the transitions of an accepted insert, in order. An actor's batch is runs
    /// of rows of one episode, so the episode's entry is looked up once per run, not per row
    /// (the sums, and their order, are the same).
    pub fn record(&mut self, batch: &Batch) {
        if let Some(&v) = batch.policy_version.iter().max() {
            self.newest_version = self.newest_version.max(v);
        }
        let n = batch.len();
        let key = |i: usize| (batch.actor_id[i], batch.episode_id[i]);
        let mut i = 0;
        while i < n {
            let k = key(i);
            let e = self.open.entry(k).or_insert((0.0, 0, self.seen));
            // The run: rows of episode k up to its end, the batch's end or another episode.
            let mut ended = false;
            while i < n && key(i) == k && !ended {
                e.0 += batch.reward[i] as f64;
                e.1 += 1;
                self.seen += 1;
                ended = batch.terminated[i] || batch.truncated[i];
                let lag = self.newest_version.saturating_sub(batch.policy_version[i]);
                self.lags.push_back(lag);
                self.lag_sum += lag;
                i += 1;
            }
            if ended {
                let (ret, len, _) = self.open.remove(&k).unwrap_or_default();
                self.episodes += 1;
                self.finished.push_back((ret, len));
                if self.finished.len() > EPISODE_WINDOW {
                    self.finished.pop_front();
                }
            }
        }
        // The lag window's oldest go once per insert (integer sums: the same as row by row).
        let excess = self.lags.len().saturating_sub(LAG_WINDOW);
        self.lag_sum -= self.lags.drain(..excess).sum::<u64>();
        if self.open.len() > MAX_OPEN {
            // Forget the episodes first seen longest ago.
            let mut order: Vec<_> = self.open.iter().map(|(k, v)| (v.2, *k)).collect();
            order.sort_unstable();
            for (_, k) in order.into_iter().take(self.open.len() - MAX_OPEN) {
                self.open.remove(&k);
            }
        }
    }

    pub fn summary(&self) -> InsertSummary {
        let n = self.finished.len().max(1) as f64;
        InsertSummary {
            episodes: self.episodes,
            episode_return_mean: self.finished.iter().map(|e| e.0).sum::<f64>() / n,
            episode_length_mean: self.finished.iter().map(|e| e.1 as f64).sum::<f64>() / n,
            policy_lag_mean: self.lag_sum as f64 / self.lags.len().max(1) as f64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use maxent_core::batch::{BatchSpec, Transition};

    fn push(b: &mut Batch, actor: u32, ep: u64, r: f32, done: bool, version: u64) {
        b.push(&Transition {
            obs: vec![0.0],
            action: vec![0.0],
            reward: r,
            next_obs: vec![0.0],
            terminated: false,
            truncated: done,
            actor_id: actor,
            episode_id: ep,
            policy_version: version,
        });
    }

    #[test]
    fn episodes_are_summed_per_actor_and_lag_is_against_the_newest_version() {
        let spec = BatchSpec {
            obs_dim: 1,
            act_dim: 1,
        };
        let mut b = Batch::with_capacity(spec, 8);
        // Two actors interleaved; actor 1's episode 0 ends after 3 steps, actor 2's after 2.
        push(&mut b, 1, 0, 1.0, false, 0);
        push(&mut b, 2, 0, 10.0, false, 0);
        push(&mut b, 1, 0, 1.0, false, 50);
        push(&mut b, 2, 0, 10.0, true, 50);
        push(&mut b, 1, 0, 1.0, true, 100);
        let mut s = InsertStats::default();
        s.record(&b);
        let m = s.summary();
        assert_eq!(m.episodes, 2);
        assert!((m.episode_return_mean - (3.0 + 20.0) / 2.0).abs() < 1e-9);
        assert!((m.episode_length_mean - 2.5).abs() < 1e-9);
        // Newest version 100: lags 100, 100, 50, 50, 0.
        assert!((m.policy_lag_mean - 60.0).abs() < 1e-9, "{m:?}");
    }

    /// The per-row bookkeeping `record` replaced (one map lookup per row), as the reference.
    fn record_per_row(s: &mut InsertStats, batch: &Batch) {
        if let Some(&v) = batch.policy_version.iter().max() {
            s.newest_version = s.newest_version.max(v);
        }
        for i in 0..batch.len() {
            let key = (batch.actor_id[i], batch.episode_id[i]);
            let seen = s.seen;
            let e = s.open.entry(key).or_insert((0.0, 0, seen));
            s.seen += 1;
            e.0 += batch.reward[i] as f64;
            e.1 += 1;
            if batch.terminated[i] || batch.truncated[i] {
                let (ret, len, _) = s.open.remove(&key).unwrap_or_default();
                s.episodes += 1;
                s.finished.push_back((ret, len));
                if s.finished.len() > EPISODE_WINDOW {
                    s.finished.pop_front();
                }
            }
            let lag = s.newest_version.saturating_sub(batch.policy_version[i]);
            s.lags.push_back(lag);
            s.lag_sum += lag;
            if s.lags.len() > LAG_WINDOW {
                s.lag_sum -= s.lags.pop_front().unwrap_or(0);
            }
        }
    }

    #[test]
    fn runs_of_one_episode_give_what_per_row_bookkeeping_gives() {
        let spec = BatchSpec {
            obs_dim: 1,
            act_dim: 1,
        };
        let mut rng = maxent_core::rng::Rng::seed(7);
        let (mut fast, mut slow) = (InsertStats::default(), InsertStats::default());
        let mut episode = [0u64; 3];
        for round in 0..200u64 {
            // Runs of one actor's rows (as actors insert), sometimes interleaved row by row.
            let mut b = Batch::with_capacity(spec, 64);
            for _ in 0..1 + rng.below(64) {
                let actor = rng.below(3);
                let done = rng.below(20) == 0;
                let r = rng.below(1000) as f32 * 0.37 - 100.0;
                push(&mut b, actor as u32, episode[actor], r, done, round);
                if done {
                    episode[actor] += 1;
                }
            }
            fast.record(&b);
            record_per_row(&mut slow, &b);
            assert_eq!(fast.open, slow.open, "round {round}");
            assert_eq!(fast.finished, slow.finished, "round {round}");
            assert_eq!(fast.lags, slow.lags, "round {round}");
            assert_eq!(
                (fast.seen, fast.episodes, fast.lag_sum),
                (slow.seen, slow.episodes, slow.lag_sum)
            );
        }
        assert!(fast.episodes > 100, "the batches ended episodes");
    }
}
