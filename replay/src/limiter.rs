//! The rate limiter: when a table may be sampled and inserted into, as Reverb's `MinSize` and
//! `SampleToInsertRatio`, and [`LimitedTable`], a thread-safe table whose blocked calls wait
//! for their turn until the caller's deadline.
//!
//! # Rules
//!
//! The limiter looks at the table's counters and size ([`LimiterState`]) and at
//! `diff = inserts × samples_per_insert − samples`:
//!
//! - Sampling needs `size ≥ min_size_to_sample`. Until the table holds that many, inserts are
//!   free of the ratio (so the table fills up).
//! - With a samples-per-insert ratio, an insert waits while it would push `diff` above
//!   `max_diff` (samples must catch up) and a sample waits while it would pull `diff` below
//!   `min_diff` (inserts must catch up). [`RateLimiterConfig::sample_to_insert_ratio`] centres the
//!   window on the diff that the fill-up phase ends at: `spi × min_size ± error_buffer`.
//!
//! Batches are all or nothing, and may be larger than the window: **a batch is let through when
//! the ratio allows its first transition** (an insert of n when `diff + spi ≤ max_diff`, a sample
//! of n when `diff − 1 ≥ min_diff`), as Reverb lets an insert through on its first item. So `diff`
//! leaves the window by at most one batch less one transition — above `max_diff` by
//! `(n_insert − 1) × spi`, below `min_diff` by `n_sample − 1` — and no batch size can deadlock the
//! limiter: with `max_diff − min_diff ≥ spi + 1` (checked by [`RateLimiterConfig::validate`]), at
//! every diff an insert or a sample is allowed.
//!
//! A sample also waits while the table cannot serve it (empty, or fewer draws left than asked
//! with max times sampled); inserts end that wait. A max-times table whose sample batches do not
//! fit the ratio window can still stall (the sampler waits for transitions the ratio does not
//! let in) — the caller's deadline then ends the wait with an error that says so.
//!
//! # Waiting
//!
//! Every blocking call takes an optional deadline. A call blocked when its deadline passes fails
//! with [`LimitError::DeadlineExceeded`], which names what it was waiting for; nothing waits
//! forever unless the caller passes no deadline. [`LimitedTable::set_limits`] changes the limits
//! at run time (prefilling from offline data: start with the min-size rule alone, insert, then
//! switch the ratio on) and wakes every waiter to re-check; the diff counts every insert and
//! sample since the table was created (or since the counters a snapshot restored), so offline
//! transitions inserted before the switch count as inserts. [`LimitedTable::close`] wakes every
//! waiter with [`LimitError::Closed`] for shutdown.
//!
//! The lock is a `std::sync::Mutex`: from async code call the blocking methods inside
//! `tokio::task::spawn_blocking`.

use crate::sampler::SamplerKind;
use crate::table::{SampleInfo, Table, TableError, MAX_SAMPLE_BATCH};
use maxent_core::batch::Batch;
use maxent_core::rng::Rng;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::sync::{Condvar, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

/// When sampling and inserting are allowed. `samples_per_insert: None` is the min-size rule
/// alone (Reverb's `MinSize`); `min_diff`/`max_diff` only matter with a ratio.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RateLimiterConfig {
    /// Transitions the table must hold before it may be sampled (at least 1).
    pub min_size_to_sample: usize,
    /// Samples per inserted transition that the limiter keeps to (the update-to-data ratio
    /// times the batch size), if any.
    #[serde(default)]
    pub samples_per_insert: Option<f64>,
    /// Lowest `inserts × spi − samples` a sample may leave.
    #[serde(default)]
    pub min_diff: f64,
    /// Highest `inserts × spi − samples` an insert may leave.
    #[serde(default)]
    pub max_diff: f64,
}

impl Default for RateLimiterConfig {
    /// Sampling as soon as the table holds one transition; no ratio.
    fn default() -> Self {
        Self::min_size(1)
    }
}

/// What the limiter decides from: the table's counters and size.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LimiterState {
    /// Transitions inserted so far.
    pub inserts: u64,
    /// Transitions sampled so far.
    pub samples: u64,
    /// Transitions held now.
    pub size: usize,
}

impl LimiterState {
    /// The state of `table`.
    pub fn of(table: &Table) -> Self {
        Self {
            inserts: table.inserted(),
            samples: table.sampled(),
            size: table.len(),
        }
    }
}

/// Why an insert or a sample has to wait.
#[derive(Clone, Debug, PartialEq)]
pub enum Blocked {
    /// Sampling waits for the table to fill up.
    MinSize { size: usize, min_size: usize },
    /// An insert waits for samples: it would push the diff past `max_diff`.
    InsertRatio { diff: f64, spi: f64, max_diff: f64 },
    /// A sample waits for inserts: it would pull the diff below `min_diff`.
    SampleRatio { diff: f64, min_diff: f64 },
    /// The table cannot serve the sample yet (empty, out of draws, zero priorities).
    Table(TableError),
}

impl fmt::Display for Blocked {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Blocked::MinSize { size, min_size } => write!(
                f,
                "the minimum size: sampling needs {min_size} transitions, the table holds {size}"
            ),
            Blocked::InsertRatio {
                diff,
                spi,
                max_diff,
            } => write!(
                f,
                "samples to keep up with the samples-per-insert ratio: inserting would raise \
                 diff {diff} by {spi} past max_diff {max_diff}"
            ),
            Blocked::SampleRatio { diff, min_diff } => write!(
                f,
                "inserts to keep up with the samples-per-insert ratio: sampling would lower \
                 diff {diff} below min_diff {min_diff}"
            ),
            Blocked::Table(e) => write!(f, "more transitions: {e}"),
        }
    }
}

impl RateLimiterConfig {
    /// Sampling once the table holds `min_size_to_sample` transitions; no ratio.
    pub fn min_size(min_size_to_sample: usize) -> Self {
        Self {
            min_size_to_sample,
            samples_per_insert: None,
            min_diff: 0.0,
            max_diff: 0.0,
        }
    }

    /// Reverb's `SampleToInsertRatio`: `samples_per_insert` samples per inserted transition,
    /// sampling from `min_size_to_sample` on, with `diff` kept within
    /// `spi × min_size ± error_buffer`. The buffer must be at least `(spi + 1) / 2` (see
    /// [`RateLimiterConfig::validate`]).
    pub fn sample_to_insert_ratio(
        samples_per_insert: f64,
        min_size_to_sample: usize,
        error_buffer: f64,
    ) -> Result<Self, LimitError> {
        if !(error_buffer.is_finite() && error_buffer >= 0.0) {
            return Err(LimitError::Config(format!(
                "error_buffer must be finite and non-negative, got {error_buffer}"
            )));
        }
        let centre = samples_per_insert * min_size_to_sample as f64;
        let config = Self {
            min_size_to_sample,
            samples_per_insert: Some(samples_per_insert),
            min_diff: centre - error_buffer,
            max_diff: centre + error_buffer,
        };
        config.validate()?;
        Ok(config)
    }

    /// Checks the config: a min size of at least 1; with a ratio, a finite positive
    /// samples-per-insert and a window `max_diff − min_diff ≥ spi + 1`, the width below which an
    /// insert and a sample could both be refused at the same diff (a deadlock).
    pub fn validate(&self) -> Result<(), LimitError> {
        if self.min_size_to_sample == 0 {
            return Err(LimitError::Config(
                "min_size_to_sample must be at least 1".into(),
            ));
        }
        if let Some(spi) = self.samples_per_insert {
            if !(spi.is_finite() && spi > 0.0) {
                return Err(LimitError::Config(format!(
                    "samples_per_insert must be finite and positive, got {spi}"
                )));
            }
            let (lo, hi) = (self.min_diff, self.max_diff);
            if lo.is_nan() || hi.is_nan() || lo == f64::INFINITY || hi == f64::NEG_INFINITY {
                return Err(LimitError::Config(format!(
                    "min_diff {lo} and max_diff {hi} must be numbers (min_diff may be -inf, \
                     max_diff +inf)"
                )));
            }
            if hi - lo < spi + 1.0 {
                return Err(LimitError::Config(format!(
                    "max_diff − min_diff = {} is too narrow for samples_per_insert {spi}: it \
                     must be at least spi + 1 = {} (an error_buffer of at least {}), or inserts \
                     and samples could block each other forever",
                    hi - lo,
                    spi + 1.0,
                    (spi + 1.0) / 2.0
                )));
            }
        }
        Ok(())
    }

    /// `inserts × spi − samples`, with a ratio.
    pub fn diff(&self, state: &LimiterState) -> Option<f64> {
        self.samples_per_insert
            .map(|spi| state.inserts as f64 * spi - state.samples as f64)
    }

    /// Why an insert of `n` transitions must wait, or `None` if it may go ahead.
    pub fn insert_blocker(&self, state: &LimiterState, n: usize) -> Option<Blocked> {
        if n == 0 || state.size < self.min_size_to_sample {
            return None;
        }
        let spi = self.samples_per_insert?;
        let diff = state.inserts as f64 * spi - state.samples as f64;
        if diff + spi <= self.max_diff {
            None
        } else {
            Some(Blocked::InsertRatio {
                diff,
                spi,
                max_diff: self.max_diff,
            })
        }
    }

    /// Why a sample of `n` transitions must wait, or `None` if it may go ahead (as far as the
    /// limiter is concerned; the table must also be able to serve it).
    pub fn sample_blocker(&self, state: &LimiterState, n: usize) -> Option<Blocked> {
        if n == 0 {
            return None;
        }
        if state.size < self.min_size_to_sample {
            return Some(Blocked::MinSize {
                size: state.size,
                min_size: self.min_size_to_sample,
            });
        }
        let diff = self.diff(state)?;
        if diff - 1.0 >= self.min_diff {
            None
        } else {
            Some(Blocked::SampleRatio {
                diff,
                min_diff: self.min_diff,
            })
        }
    }

    /// Whether an insert of `n` transitions may go ahead now.
    pub fn can_insert(&self, state: &LimiterState, n: usize) -> bool {
        self.insert_blocker(state, n).is_none()
    }

    /// Whether a sample of `n` transitions may go ahead now.
    pub fn can_sample(&self, state: &LimiterState, n: usize) -> bool {
        self.sample_blocker(state, n).is_none()
    }
}

/// Errors from a [`LimitedTable`].
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LimitError {
    /// The call was still blocked when its deadline passed (gRPC `DEADLINE_EXCEEDED`).
    #[error("{op} of {n} on table {table:?} gave up after {waited:?} waiting for {reason}")]
    DeadlineExceeded {
        table: String,
        op: &'static str,
        n: usize,
        waited: Duration,
        reason: Blocked,
    },
    /// The table was closed (shutdown) before or while the call waited.
    #[error("the replay table is closed: the service is shutting down")]
    Closed,
    /// The table refused the request (bad batch, a sample it can never serve).
    #[error(transparent)]
    Table(#[from] TableError),
    /// An invalid rate limiter config.
    #[error("invalid rate limiter: {0}")]
    Config(String),
}

/// How often calls had to wait, and how many gave up at their deadline.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct WaitStats {
    pub insert_waits: u64,
    pub insert_timeouts: u64,
    pub sample_waits: u64,
    pub sample_timeouts: u64,
}

/// A snapshot of a [`LimitedTable`]'s state, for status endpoints and metrics.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LimiterInfo {
    pub name: String,
    pub size: usize,
    pub capacity: usize,
    pub inserted: u64,
    pub sampled: u64,
    pub sampler: SamplerKind,
    pub max_times_sampled: Option<u32>,
    pub config: RateLimiterConfig,
    /// `inserted × spi − sampled`, with a ratio.
    pub diff: Option<f64>,
    pub waits: WaitStats,
    pub closed: bool,
    /// Episodes and policy lag of the inserts.
    pub inserts: crate::episodes::InsertSummary,
}

struct Inner {
    table: Table,
    config: RateLimiterConfig,
    closed: bool,
    stats: WaitStats,
}

/// A table behind a mutex, with the rate limiter in front: share it with `Arc` between the
/// threads that insert and sample.
pub struct LimitedTable {
    inner: Mutex<Inner>,
    /// Signalled when an insert may have become possible (after samples, limit changes).
    insertable: Condvar,
    /// Signalled when a sample may have become possible (after inserts, limit changes).
    sampleable: Condvar,
}

impl fmt::Debug for LimitedTable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_tuple("LimitedTable").field(&self.info()).finish()
    }
}

impl LimitedTable {
    /// Puts `table` behind the limiter `config` (checked).
    pub fn new(table: Table, config: RateLimiterConfig) -> Result<Self, LimitError> {
        config.validate()?;
        Ok(Self {
            inner: Mutex::new(Inner {
                table,
                config,
                closed: false,
                stats: WaitStats::default(),
            }),
            insertable: Condvar::new(),
            sampleable: Condvar::new(),
        })
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        // A panic elsewhere while holding the lock leaves the table as it was between
        // operations (they do not panic midway), so carry on with it.
        self.inner.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Waits on `cv` until woken or `deadline`; `Err(guard)` if the deadline has passed.
    fn wait<'a>(
        cv: &Condvar,
        guard: MutexGuard<'a, Inner>,
        deadline: Option<Instant>,
    ) -> Result<MutexGuard<'a, Inner>, MutexGuard<'a, Inner>> {
        match deadline {
            None => Ok(cv.wait(guard).unwrap_or_else(PoisonError::into_inner)),
            Some(d) => {
                let now = Instant::now();
                if now >= d {
                    return Err(guard);
                }
                let (g, _) = cv
                    .wait_timeout(guard, d - now)
                    .unwrap_or_else(PoisonError::into_inner);
                Ok(g)
            }
        }
    }

    /// Inserts every transition of `batch` once the limiter allows it (see the module docs),
    /// waiting at most until `deadline` (`None`: no limit). A bad batch fails at once, without
    /// waiting; a batch is inserted whole or not at all.
    pub fn insert(&self, batch: &Batch, deadline: Option<Instant>) -> Result<(), LimitError> {
        self.insert_then(batch, deadline, |_| ())
    }

    /// [`LimitedTable::insert`], then `then` on the table while its lock is still held, so that
    /// what `then` records (the service's write-ahead-log submission) is ordered exactly as the
    /// inserts are.
    pub fn insert_then<R>(
        &self,
        batch: &Batch,
        deadline: Option<Instant>,
        then: impl FnOnce(&mut Table) -> R,
    ) -> Result<R, LimitError> {
        let r =
            self.insert_admitted_then(batch, deadline, |_| None::<std::convert::Infallible>, then)?;
        Ok(r.unwrap_or_else(|never| match never {}))
    }

    /// [`LimitedTable::insert_then`] for a batch that `turn_away` may refuse: it looks at the
    /// table under the lock before the limiter is asked (and again after every wait, since the
    /// table may have changed meanwhile); `Some(s)` returns `Ok(Err(s))` at once, inserting
    /// nothing and waiting no more. Exactly-once inserts check a batch's producer tag with it.
    pub fn insert_admitted_then<R, S>(
        &self,
        batch: &Batch,
        deadline: Option<Instant>,
        turn_away: impl Fn(&Table) -> Option<S>,
        then: impl FnOnce(&mut Table) -> R,
    ) -> Result<Result<R, S>, LimitError> {
        let start = Instant::now();
        let n = batch.len();
        let mut g = self.lock();
        g.table.check_batch(batch)?;
        let mut waited = false;
        loop {
            if g.closed {
                return Err(LimitError::Closed);
            }
            if let Some(s) = turn_away(&g.table) {
                return Ok(Err(s));
            }
            let state = LimiterState::of(&g.table);
            let Some(reason) = g.config.insert_blocker(&state, n) else {
                g.table.insert_checked(batch);
                let r = then(&mut g.table);
                drop(g);
                self.sampleable.notify_all();
                return Ok(Ok(r));
            };
            if !waited {
                waited = true;
                g.stats.insert_waits += 1;
            }
            g = match Self::wait(&self.insertable, g, deadline) {
                Ok(g) => g,
                Err(mut g) => {
                    g.stats.insert_timeouts += 1;
                    return Err(LimitError::DeadlineExceeded {
                        table: g.table.name().to_string(),
                        op: "insert",
                        n,
                        waited: start.elapsed(),
                        reason,
                    });
                }
            };
        }
    }

    /// Draws `n` transitions with the table's sampler into `out` once the limiter allows it and
    /// the table can serve it, waiting at most until `deadline` (`None`: no limit). A sample the
    /// table can never serve (over [`MAX_SAMPLE_BATCH`], or more draws than the whole capacity
    /// allows with max times sampled) fails at once.
    pub fn sample(
        &self,
        n: usize,
        rng: &mut Rng,
        out: &mut Batch,
        deadline: Option<Instant>,
    ) -> Result<SampleInfo, LimitError> {
        let mut info = SampleInfo::default();
        self.sample_into(n, rng, out, &mut info, deadline)?;
        Ok(info)
    }

    /// [`LimitedTable::sample`] into a caller-owned `info`, so that a loop reuses its
    /// allocations.
    pub fn sample_into(
        &self,
        n: usize,
        rng: &mut Rng,
        out: &mut Batch,
        info: &mut SampleInfo,
        deadline: Option<Instant>,
    ) -> Result<(), LimitError> {
        self.sample_then(n, None, rng, out, info, deadline, |_| ())
    }

    /// [`LimitedTable::sample_into`], then `then` on the table while its lock is still held (the
    /// service logs the sample count there, in order with the inserts).
    #[allow(clippy::too_many_arguments)]
    pub fn sample_then<R>(
        &self,
        n: usize,
        newest: Option<usize>,
        rng: &mut Rng,
        out: &mut Batch,
        info: &mut SampleInfo,
        deadline: Option<Instant>,
        then: impl FnOnce(&mut Table) -> R,
    ) -> Result<R, LimitError> {
        let start = Instant::now();
        let mut g = self.lock();
        let most = match g.table.max_times_sampled() {
            Some(m) => (g.table.capacity() as u64 * m as u64).min(MAX_SAMPLE_BATCH as u64),
            None => MAX_SAMPLE_BATCH as u64,
        };
        {
            if n as u64 > most {
                return Err(TableError::BatchTooLarge {
                    table: g.table.name().to_string(),
                    n,
                    max: most,
                }
                .into());
            }
        }
        let mut waited = false;
        loop {
            if g.closed {
                return Err(LimitError::Closed);
            }
            let state = LimiterState::of(&g.table);
            let blocker = match g.config.sample_blocker(&state, n) {
                Some(b) => Some(b),
                None if n == 0 => None,
                None => match g.table.check_sample(n) {
                    Ok(()) => None,
                    Err(e @ TableError::BatchTooLarge { .. }) => return Err(e.into()),
                    Err(e) => Some(Blocked::Table(e)),
                },
            };
            let Some(reason) = blocker else {
                if n == 0 {
                    out.clear();
                    info.keys.clear();
                    info.probabilities.clear();
                    return Ok(then(&mut g.table));
                }
                g.table.sample_newest_into(n, newest, rng, out, info)?;
                let r = then(&mut g.table);
                drop(g);
                self.insertable.notify_all();
                return Ok(r);
            };
            if !waited {
                waited = true;
                g.stats.sample_waits += 1;
            }
            g = match Self::wait(&self.sampleable, g, deadline) {
                Ok(g) => g,
                Err(mut g) => {
                    g.stats.sample_timeouts += 1;
                    return Err(LimitError::DeadlineExceeded {
                        table: g.table.name().to_string(),
                        op: "sample",
                        n,
                        waited: start.elapsed(),
                        reason,
                    });
                }
            };
        }
    }

    /// [`Table::update_priorities`] under the lock; returns how many keys were still held.
    pub fn update_priorities(&self, keys: &[u64], priorities: &[f64]) -> Result<usize, LimitError> {
        let applied = self.lock().table.update_priorities(keys, priorities)?;
        // Priorities can turn an all-zero table sampleable.
        self.sampleable.notify_all();
        Ok(applied)
    }

    /// Sets β of a prioritized table (see [`Table::set_beta`]).
    pub fn set_beta(&self, beta: f64) -> Result<(), LimitError> {
        Ok(self.lock().table.set_beta(beta)?)
    }

    /// Replaces the limits (checked) and wakes every waiter to re-check against them.
    pub fn set_limits(&self, config: RateLimiterConfig) -> Result<(), LimitError> {
        config.validate()?;
        self.lock().config = config;
        self.wake_all();
        Ok(())
    }

    /// The limits in force.
    pub fn limits(&self) -> RateLimiterConfig {
        self.lock().config
    }

    /// Sizes, counters, limits and wait statistics.
    pub fn info(&self) -> LimiterInfo {
        let g = self.lock();
        let t = &g.table;
        LimiterInfo {
            name: t.name().to_string(),
            size: t.len(),
            capacity: t.capacity(),
            inserted: t.inserted(),
            sampled: t.sampled(),
            sampler: t.sampler(),
            max_times_sampled: t.max_times_sampled(),
            config: g.config,
            diff: g.config.diff(&LimiterState::of(t)),
            waits: g.stats,
            closed: g.closed,
            inserts: t.insert_summary(),
        }
    }

    /// Runs `f` on the table under the lock (snapshots, restores, direct inserts that bypass
    /// the limiter), then wakes every waiter, since `f` may have changed what they wait on.
    pub fn with_table<R>(&self, f: impl FnOnce(&mut Table) -> R) -> R {
        let r = f(&mut self.lock().table);
        self.wake_all();
        r
    }

    /// Makes every waiting and later insert and sample return [`LimitError::Closed`];
    /// [`LimitedTable::with_table`] and [`LimitedTable::info`] keep working (for a final
    /// snapshot).
    pub fn close(&self) {
        self.lock().closed = true;
        self.wake_all();
    }

    /// Whether [`LimitedTable::close`] was called.
    pub fn is_closed(&self) -> bool {
        self.lock().closed
    }

    fn wake_all(&self) {
        self.insertable.notify_all();
        self.sampleable.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn st(inserts: u64, samples: u64, size: usize) -> LimiterState {
        LimiterState {
            inserts,
            samples,
            size,
        }
    }

    #[test]
    fn min_size_rule() {
        let c = RateLimiterConfig::min_size(10);
        assert!(!c.can_sample(&st(9, 0, 9), 1));
        assert!(c.can_sample(&st(10, 0, 10), 1000));
        assert!(c.can_insert(&st(1_000_000, 0, 10), 1000));
        assert_eq!(c.diff(&st(5, 5, 5)), None);
    }

    #[test]
    fn ratio_window_from_error_buffer() {
        let c = RateLimiterConfig::sample_to_insert_ratio(4.0, 100, 50.0).unwrap();
        assert_eq!((c.min_diff, c.max_diff), (350.0, 450.0));
        // Fill-up: inserts are free below min size, sampling is not allowed.
        assert!(c.can_insert(&st(99, 0, 99), 1));
        assert!(!c.can_sample(&st(99, 0, 99), 1));
        // At min size the diff is 400, the window's centre.
        let s = st(100, 0, 100);
        assert_eq!(c.diff(&s), Some(400.0));
        assert!(c.can_sample(&s, 1));
        assert!(c.can_insert(&s, 1));
        // 112 inserts: diff 448, one more insert would reach 452 > 450.
        assert!(!c.can_insert(&st(112, 0, 112), 1));
        assert!(c.can_insert(&st(112, 2, 112), 1));
        // Samples down to 351: one more would be 350 - fine, 350 → 349 not.
        assert!(c.can_sample(&st(100, 49, 100), 1));
        assert!(!c.can_sample(&st(100, 50, 100), 1));
        // First-item rule: a big batch goes through when its first transition fits.
        assert!(c.can_insert(&st(100, 0, 100), 10_000));
        assert!(c.can_sample(&st(100, 49, 100), 10_000));
        // Blockers say why.
        assert!(matches!(
            c.sample_blocker(&st(50, 0, 50), 1),
            Some(Blocked::MinSize {
                size: 50,
                min_size: 100
            })
        ));
        assert!(matches!(
            c.insert_blocker(&st(112, 0, 112), 1),
            Some(Blocked::InsertRatio { .. })
        ));
    }

    #[test]
    fn config_validation() {
        assert!(RateLimiterConfig::min_size(0).validate().is_err());
        assert!(RateLimiterConfig::sample_to_insert_ratio(0.0, 10, 5.0).is_err());
        assert!(RateLimiterConfig::sample_to_insert_ratio(f64::NAN, 10, 5.0).is_err());
        assert!(RateLimiterConfig::sample_to_insert_ratio(1.0, 10, -1.0).is_err());
        let e = RateLimiterConfig::sample_to_insert_ratio(8.0, 10, 4.0).unwrap_err();
        assert!(e.to_string().contains("too narrow"), "{e}");
        assert!(RateLimiterConfig::sample_to_insert_ratio(8.0, 10, 4.5).is_ok());
        let open = RateLimiterConfig {
            min_size_to_sample: 1,
            samples_per_insert: Some(1.0),
            min_diff: f64::NEG_INFINITY,
            max_diff: f64::INFINITY,
        };
        assert!(open.validate().is_ok());
        assert!(open.can_insert(&st(1 << 40, 0, 5), 1));
    }

    #[test]
    fn config_serde_defaults() {
        let c: RateLimiterConfig = serde_json::from_str(r#"{"min_size_to_sample": 5}"#).unwrap();
        assert_eq!(c, RateLimiterConfig::min_size(5));
    }
}
