//! The replay service itself, independent of transport: named tables behind rate limiters, a
//! write-ahead log that makes every acknowledged insert durable, background snapshots, and
//! restore on start. The gRPC and shared-memory servers are thin layers over [`Replay`].
//!
//! Consistency between tables, log and snapshots: an insert's log record is submitted while its
//! table's lock is held, right after the insert, so the log's order per table is the table's
//! order; a snapshot copies each table under its lock together with the log position at that
//! moment (`covered_seq` per table, kept in the snapshot's `extra`). Restore loads the newest
//! valid snapshot, then replays each table's records above its own `covered_seq` — nothing is
//! applied twice and nothing acknowledged is missing. Sample counts are logged the same way
//! (without waiting for the disk), so the limiter's counters survive a restart too.

use crate::config::{ReplayConfig, TableConfig};
use crate::error::ReplayError;
use crate::limiter::{LimitError, LimitedTable, RateLimiterConfig};
use crate::producers::{Admit, ProducerTag, Producers};
use crate::snapshot::{self, Snapshotter, TableSnapshot};
use crate::table::{SampleInfo, Table};
use crate::wal::{Wal, WalOptions};
use maxent_core::batch::{Batch, BatchSpec};
use maxent_core::rng::Rng;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// What happened at start: what was restored and whether a damaged log tail was cut.
#[derive(Clone, Debug, Default)]
pub struct RestoreReport {
    pub snapshot: Option<PathBuf>,
    pub snapshot_covered_seq: u64,
    pub wal_records_applied: u64,
    pub wal_tail: Option<String>,
    pub tables: Vec<(String, usize, u64)>,
}

/// An acknowledged insert.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Inserted {
    /// The log seq of the batch (of its first copy, for a duplicate; 0 when that copy predates
    /// the last restart).
    pub seq: u64,
    /// The batch had been stored already (a resend); nothing was stored now.
    pub duplicate: bool,
}

/// An insert that is in the table and queued for the log, not yet durable
/// ([`Replay::insert_tagged_staged`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Staged {
    pub inserted: Inserted,
    /// The log seq to wait for ([`Replay::wait_durable`]) before acknowledging it.
    pub wait_for: u64,
}

/// One sampled batch with its keys and probabilities.
#[derive(Clone, Debug, Default)]
pub struct Sampled {
    pub batch: Batch,
    pub info: SampleInfo,
}

struct TableEntry {
    config: TableConfig,
    table: LimitedTable,
}

/// The replay service.
pub struct Replay {
    tables: HashMap<String, TableEntry>,
    wal: Wal,
    snapshots: Snapshotter,
    data_dir: PathBuf,
    config: ReplayConfig,
    rng: Mutex<Rng>,
    last_snapshot_seq: AtomicU64,
    duplicates: AtomicU64,
    /// When free space was last looked up, and what it was.
    free_space: Mutex<(Option<Instant>, u64)>,
}

/// Bytes available to an unprivileged writer on `dir`'s file system.
fn free_bytes(dir: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(dir.as_os_str().as_bytes()).ok()?;
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c` is a NUL-terminated path and `s` a writable statvfs the call fills.
    let rc = unsafe { libc::statvfs(c.as_ptr(), &mut s) };
    (rc == 0).then(|| s.f_bavail as u64 * s.f_frsize as u64)
}

fn limits(t: &TableConfig) -> Result<RateLimiterConfig, ReplayError> {
    let c = match t.samples_per_insert {
        None => RateLimiterConfig::min_size(t.min_size_to_sample),
        Some(spi) => {
            RateLimiterConfig::sample_to_insert_ratio(spi, t.min_size_to_sample, t.error_buffer)
                .map_err(|e| ReplayError::InvalidArgument(e.to_string()))?
        }
    };
    Ok(c)
}

fn limit_err(e: LimitError) -> ReplayError {
    match e {
        LimitError::DeadlineExceeded { .. } => ReplayError::DeadlineExceeded(e.to_string()),
        LimitError::Closed => ReplayError::Closed,
        LimitError::Table(t) => ReplayError::InvalidArgument(t.to_string()),
        LimitError::Config(c) => ReplayError::InvalidArgument(c),
    }
}

fn internal(e: impl std::fmt::Display) -> ReplayError {
    ReplayError::Internal(e.to_string())
}

fn deadline(timeout: Option<Duration>) -> Option<Instant> {
    timeout.map(|t| Instant::now() + t)
}

impl Replay {
    /// Opens (or creates) the service's data in `data_dir`, restoring snapshot and log.
    pub fn open(
        config: ReplayConfig,
        data_dir: &Path,
    ) -> Result<(Self, RestoreReport), ReplayError> {
        config
            .validate()
            .map_err(|e| ReplayError::InvalidArgument(e.0))?;
        let snap_dir = data_dir.join("snapshots");
        let wal_dir = data_dir.join("wal");
        let loaded = snapshot::load_latest_report(&snap_dir).map_err(internal)?;
        let mut report = RestoreReport::default();
        let mut tables: HashMap<String, (TableConfig, Table, u64)> = HashMap::new();
        for tc in &config.tables {
            let spec = BatchSpec {
                obs_dim: tc.obs_dim,
                act_dim: tc.act_dim,
            };
            let t = Table::with_sampler(
                &tc.name,
                spec,
                tc.capacity,
                tc.sampler,
                tc.max_times_sampled,
            )
            .map_err(|e| ReplayError::InvalidArgument(e.to_string()))?;
            tables.insert(tc.name.clone(), (tc.clone(), t, 0));
        }
        let mut recover_after = None;
        if let Some(l) = loaded.loaded {
            report.snapshot = Some(l.path.clone());
            report.snapshot_covered_seq = l.covered_seq;
            recover_after = Some(l.covered_seq);
            for s in l.tables {
                let Some((_, t, covered)) = tables.get_mut(&s.name) else {
                    tracing::warn!(table = %s.name, "snapshot has a table the config no longer defines; dropped");
                    continue;
                };
                if s.spec != t.spec() {
                    return Err(ReplayError::FailedPrecondition(format!(
                        "table {:?}: snapshot holds dims {:?}, config says {:?}",
                        s.name,
                        s.spec,
                        t.spec()
                    )));
                }
                if !s.contents.is_empty() {
                    t.insert(&s.contents).map_err(internal)?;
                }
                t.set_counters(s.inserted, s.sampled);
                if let Some(p) = s.extra.get("producers") {
                    *t.producers_mut() = Producers::from_json(p)
                        .map_err(|e| internal(format!("snapshot table {:?}: {e}", s.name)))?;
                }
                *covered = s
                    .extra
                    .get("covered_seq")
                    .and_then(|v| v.as_u64())
                    .unwrap_or(l.covered_seq);
            }
        }
        let (wal, recovery) = Wal::open(
            &wal_dir,
            WalOptions {
                sync: config.sync,
                recover_after,
                ..Default::default()
            },
        )
        .map_err(internal)?;
        if let Some(tail) = &recovery.tail {
            tracing::warn!("write-ahead log: {tail}");
            report.wal_tail = Some(tail.to_string());
        }
        for rec in &recovery.records {
            let Some((_, t, covered)) = tables.get_mut(&rec.table) else {
                continue;
            };
            if rec.seq <= *covered {
                continue;
            }
            rec.apply(t).map_err(internal)?;
            report.wal_records_applied += 1;
        }
        let mut entries = HashMap::new();
        for (name, (tc, t, _)) in tables {
            report.tables.push((name.clone(), t.len(), t.inserted()));
            let table = LimitedTable::new(t, limits(&tc)?).map_err(limit_err)?;
            entries.insert(name, TableEntry { config: tc, table });
        }
        report.tables.sort();
        let snapshots = Snapshotter::new(&snap_dir).map_err(internal)?;
        Ok((
            Self {
                tables: entries,
                wal,
                snapshots,
                data_dir: data_dir.to_path_buf(),
                config,
                rng: Mutex::new(Rng::from_entropy()),
                last_snapshot_seq: AtomicU64::new(report.snapshot_covered_seq),
                duplicates: AtomicU64::new(0),
                free_space: Mutex::new((None, u64::MAX)),
            },
            report,
        ))
    }

    pub fn config(&self) -> &ReplayConfig {
        &self.config
    }

    pub fn data_dir(&self) -> &Path {
        &self.data_dir
    }

    fn table(&self, name: &str) -> Result<&TableEntry, ReplayError> {
        self.tables
            .get(name)
            .ok_or_else(|| ReplayError::UnknownTable(name.to_string()))
    }

    /// Inserts `batch` into `table` once its limiter allows, returning the log sequence number
    /// once the batch is durable. All or nothing.
    pub fn insert(
        &self,
        table: &str,
        batch: &Batch,
        timeout: Option<Duration>,
    ) -> Result<u64, ReplayError> {
        self.insert_tagged(table, batch, None, timeout)
            .map(|i| i.seq)
    }

    /// [`Replay::insert`] of a batch its producer tagged (see [`crate::producers`]): a batch
    /// already stored is acknowledged again, once durable, without storing it twice; a stale
    /// epoch is refused with `FailedPrecondition`.
    pub fn insert_tagged(
        &self,
        table: &str,
        batch: &Batch,
        producer: Option<&ProducerTag>,
        timeout: Option<Duration>,
    ) -> Result<Inserted, ReplayError> {
        let staged = self.insert_tagged_staged(table, batch, producer, timeout)?;
        self.wait_durable(staged.wait_for)?;
        Ok(staged.inserted)
    }

    /// Blocks until the log holds everything up to `seq` durably (0: nothing to wait for),
    /// leading a group commit if none is in flight.
    pub fn wait_durable(&self, seq: u64) -> Result<(), ReplayError> {
        if seq == 0 {
            return Ok(());
        }
        self.wal.wait_durable(seq).map_err(internal)
    }

    /// [`Replay::insert_tagged`] without the wait: the batch is in the table and queued for
    /// the log, and may be acknowledged once [`Replay::wait_durable`] of `wait_for` returned.
    /// For a server that answers many inserts with one wait (the shm server's group commit).
    pub fn insert_tagged_staged(
        &self,
        table: &str,
        batch: &Batch,
        producer: Option<&ProducerTag>,
        timeout: Option<Duration>,
    ) -> Result<Staged, ReplayError> {
        let e = self.table(table)?;
        if batch.is_empty() {
            return Err(ReplayError::InvalidArgument("empty batch".into()));
        }
        if batch.len() > self.config.max_batch {
            return Err(ReplayError::ResourceExhausted(format!(
                "batch of {} transitions is over the limit of {} per insert",
                batch.len(),
                self.config.max_batch
            )));
        }
        if let Some(p) = producer {
            p.validate().map_err(ReplayError::InvalidArgument)?;
        }
        self.check_free_space()?;
        let record = self
            .wal
            .prepare_tagged(table, batch, producer)
            .map_err(internal)?;
        let turn_away = |t: &Table| match producer.map(|p| t.producers().admit(p)) {
            None | Some(Admit::New) => None,
            Some(other) => Some(other),
        };
        let outcome = e
            .table
            .insert_admitted_then(batch, deadline(timeout), turn_away, |t| {
                let seq = self.wal.submit(record)?;
                if let Some(p) = producer {
                    t.producers_mut().record(p, seq);
                }
                Ok::<u64, crate::wal::WalError>(seq)
            })
            .map_err(limit_err)?;
        match outcome {
            Ok(seq) => {
                let seq = seq.map_err(internal)?;
                Ok(Staged {
                    inserted: Inserted {
                        seq,
                        duplicate: false,
                    },
                    wait_for: seq,
                })
            }
            Err(Admit::Duplicate { wal_seq }) => {
                self.duplicates.fetch_add(1, Ordering::Relaxed);
                // The first copy may still be on its way to the disk (0: from before a restart).
                Ok(Staged {
                    inserted: Inserted {
                        seq: wal_seq,
                        duplicate: true,
                    },
                    wait_for: wal_seq,
                })
            }
            Err(Admit::Fenced { current_epoch }) => {
                let p = producer.expect("only tagged inserts are fenced");
                Err(ReplayError::FailedPrecondition(format!(
                    "producer {:?} epoch {} is fenced: table {table:?} already holds epoch \
                     {current_epoch} of it (a newer incarnation is running; this one must stop)",
                    p.id, p.epoch
                )))
            }
            Err(Admit::New) => unreachable!("new batches are not turned away"),
        }
    }

    /// Refuses inserts while the data dir's file system has less than `min_free_bytes` free
    /// (looked up at most every 100 ms), so the log is never cut short by a full disk.
    fn check_free_space(&self) -> Result<(), ReplayError> {
        let reserve = self.config.min_free_bytes;
        if reserve == 0 {
            return Ok(());
        }
        let mut g = self.free_space.lock().unwrap_or_else(|p| p.into_inner());
        let stale =
            g.0.is_none_or(|t| t.elapsed() >= Duration::from_millis(100));
        if stale {
            if let Some(free) = free_bytes(&self.data_dir) {
                *g = (Some(Instant::now()), free);
            }
        }
        let free = g.1;
        drop(g);
        if free < reserve {
            return Err(ReplayError::ResourceExhausted(format!(
                "replay's data dir {} has {} MiB free, under its reserve of {} MiB \
                 (min_free_bytes): inserts are refused until space is freed; sampling goes on",
                self.data_dir.display(),
                free >> 20,
                reserve >> 20
            )));
        }
        Ok(())
    }

    /// What `table` remembers of its producers, as in its snapshots (`[[id, epoch, seq], …]`).
    pub fn producers_json(&self, table: &str) -> Result<serde_json::Value, ReplayError> {
        Ok(self
            .table(table)?
            .table
            .with_table(|t| t.producers().to_json()))
    }

    /// Tagged inserts acknowledged as duplicates since start.
    pub fn duplicate_inserts(&self) -> u64 {
        self.duplicates.load(Ordering::Relaxed)
    }

    /// Samples `n` transitions from `table` once its limiter allows.
    pub fn sample(
        &self,
        table: &str,
        n: usize,
        timeout: Option<Duration>,
    ) -> Result<Sampled, ReplayError> {
        self.sample_newest(table, n, None, timeout)
    }

    /// [`Replay::sample`] from the `newest` most recently inserted transitions only (a
    /// recency window; `None`: all), see `Table::sample_newest_into`.
    pub fn sample_newest(
        &self,
        table: &str,
        n: usize,
        newest: Option<usize>,
        timeout: Option<Duration>,
    ) -> Result<Sampled, ReplayError> {
        let e = self.table(table)?;
        if n == 0 {
            return Err(ReplayError::InvalidArgument(
                "batch_size must be at least 1".into(),
            ));
        }
        let mut rng = self.rng.lock().unwrap_or_else(|p| p.into_inner()).fork(0);
        let mut out = Sampled::default();
        let wal = &self.wal;
        e.table
            .sample_then(
                n,
                newest,
                &mut rng,
                &mut out.batch,
                &mut out.info,
                deadline(timeout),
                |_| {
                    // Logged without waiting for the disk: a count, not data.
                    wal.prepare_sampled(table, n as u64)
                        .and_then(|r| wal.submit(r))
                },
            )
            .map_err(limit_err)?
            .map_err(internal)?;
        Ok(out)
    }

    /// Sets the priorities of sampled `keys` (those still held; their count is returned) and,
    /// with `beta`, the table's importance-sampling exponent first.
    pub fn update_priorities(
        &self,
        table: &str,
        keys: &[u64],
        priorities: &[f64],
        beta: Option<f64>,
    ) -> Result<usize, ReplayError> {
        if keys.len() != priorities.len() {
            return Err(ReplayError::InvalidArgument(format!(
                "{} keys but {} priorities",
                keys.len(),
                priorities.len()
            )));
        }
        let t = &self.table(table)?.table;
        if let Some(beta) = beta {
            t.set_beta(beta).map_err(limit_err)?;
        }
        t.update_priorities(keys, priorities).map_err(limit_err)
    }

    pub fn set_limits(&self, table: &str, config: RateLimiterConfig) -> Result<(), ReplayError> {
        self.table(table)?
            .table
            .set_limits(config)
            .map_err(limit_err)
    }

    /// Per-table state, in name order.
    pub fn info(&self) -> Vec<crate::limiter::LimiterInfo> {
        let mut v: Vec<_> = self.tables.values().map(|e| e.table.info()).collect();
        v.sort_by(|a, b| a.name.cmp(&b.name));
        v
    }

    pub fn wal_seq(&self) -> u64 {
        self.wal.next_seq().saturating_sub(1)
    }

    pub fn last_snapshot_seq(&self) -> u64 {
        self.last_snapshot_seq.load(Ordering::Relaxed)
    }

    /// Copies every table (each under its own lock, briefly) and writes the snapshot on the
    /// snapshot thread. With `wait`, returns once it is durable (and the log before it pruned).
    pub fn checkpoint(&self, wait: bool) -> Result<Option<(u64, PathBuf)>, ReplayError> {
        // Collect a finished earlier snapshot first, so `submit` does not report busy.
        if let Some(done) = self.snapshots.wait() {
            self.finish_snapshot(done)?;
        }
        let mut copies = Vec::with_capacity(self.tables.len());
        let mut covered_min = u64::MAX;
        for e in self.tables.values() {
            let snap = e.table.with_table(|t| {
                let covered = self.wal.next_seq().saturating_sub(1);
                let extra = serde_json::json!({
                    "covered_seq": covered,
                    "producers": t.producers().to_json(),
                });
                (TableSnapshot::capture(t, extra), covered)
            });
            covered_min = covered_min.min(snap.1);
            copies.push(snap.0);
        }
        self.snapshots
            .submit(covered_min, copies)
            .map_err(internal)?;
        if !wait {
            return Ok(None);
        }
        match self.snapshots.wait() {
            Some(done) => self.finish_snapshot(done).map(Some),
            None => Ok(None),
        }
    }

    fn finish_snapshot(
        &self,
        done: Result<snapshot::SnapshotDone, snapshot::SnapshotError>,
    ) -> Result<(u64, PathBuf), ReplayError> {
        let done = done.map_err(internal)?;
        self.last_snapshot_seq
            .store(done.covered_seq, Ordering::Relaxed);
        self.wal
            .truncate_before(done.wal_keep_from)
            .map_err(internal)?;
        tracing::info!(path = %done.path.display(), covered_seq = done.covered_seq, ms = done.write_time.as_millis() as u64, "snapshot written");
        Ok((done.covered_seq, done.path))
    }

    /// Makes logged sample counts durable (inserts are durable before their ack already); the
    /// server calls this on a timer.
    pub fn sync(&self) -> Result<(), ReplayError> {
        self.wal.sync().map_err(internal)
    }

    /// Wakes every blocked call with `Closed`.
    pub fn close(&self) {
        for e in self.tables.values() {
            e.table.close();
        }
    }

    /// Every transition `table` holds, oldest first (for exports and checks).
    pub fn contents(&self, table: &str) -> Result<Batch, ReplayError> {
        Ok(self.table(table)?.table.with_table(|t| t.contents()))
    }

    /// The table configs, by name.
    pub fn table_configs(&self) -> impl Iterator<Item = &TableConfig> {
        self.tables.values().map(|e| &e.config)
    }
}

/// Shared handle used by the servers.
pub type SharedReplay = Arc<Replay>;
