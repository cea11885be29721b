//! Snapshots of the replay tables: full copies written in the background, so the write-ahead
//! log only has to be kept from the last snapshot on.
//!
//! A snapshot file `snapshot-<generation, 12 digits>.msnap` holds every table's contents
//! (oldest first), counters and caller settings, and the `covered_seq`: every WAL record with
//! `seq <= covered_seq` is in it, none above is.
//!
//! ```text
//! "MXSNAP01" (8) | covered_seq u64 | n_tables u32
//! per table:  meta_len u32 | meta JSON {name, spec, capacity, inserted, sampled, rows, extra}
//!             batch_len u64 | batch (crate::codec::encode_batch)
//! trailer:    body_len u64 (bytes before the trailer) | crc32 of those bytes u32 | "MXSNEND1"
//! ```
//!
//! A file is written under a temporary name, fsynced, renamed into place and the directory
//! fsynced, so a crash leaves either the whole file or none; the checksum catches later damage.
//! [`load_latest`] takes the newest snapshot that checks out, skipping (and reporting) damaged
//! ones, so the newest [`KEEP_SNAPSHOTS`] are kept. Because a restore may fall back to the
//! older one, the WAL must be kept from that one's `covered_seq` on: [`wal_truncation_point`].
//!
//! **Not stopping the service.** [`TableSnapshot::capture`] is the only part that needs a
//! table's lock: an in-memory copy of the contents. Measured with `bench_snapshot_1m` in
//! `tests/durability.rs` on the 2-vCPU dev machine, for 1M Pendulum transitions (obs 3, act 1):
//! the copy (`Table::contents`) takes about 48 ms (a bare `Batch::clone` of the same data
//! 33 ms); the 54 MB write with checksum, fsync and rename about 55 ms, on the
//! [`Snapshotter`]'s thread while inserts and samples go on; reading it back and verifying it
//! about 100 ms.
//!
//! **Restore.** Load the latest snapshot; for each table create it fresh, insert its contents
//! and `set_counters(inserted, sampled)` ([`TableSnapshot::restore`] does both); open the WAL
//! with `recover_after = Some(covered_seq)` and apply each record to its table, in order
//! (`WalRecord::apply`: inserts its batch, adds its sample count). The `inserted` counters then
//! equal their values when the service stopped, and `sampled` its value at the last group
//! commit.

use std::collections::HashSet;
use std::fs::{self, File};
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use maxent_core::batch::{Batch, BatchSpec};
use serde::{Deserialize, Serialize};

use crate::codec::{encode_batch, encoded_batch_len, read_batch, DecodeError, Reader};
use crate::table::{Table, TableError};

/// Snapshots kept on disk: the newest and one fallback.
pub const KEEP_SNAPSHOTS: usize = 2;

const MAGIC: &[u8; 8] = b"MXSNAP01";
const END_MAGIC: &[u8; 8] = b"MXSNEND1";
const HEADER_BYTES: usize = 20;
const TRAILER_BYTES: usize = 20;
const MAX_META_BYTES: usize = 16 << 20;

/// Errors from writing, reading or restoring snapshots.
#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    #[error("snapshot I/O failed on {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("snapshot {path} is damaged: {reason}")]
    Corrupt { path: PathBuf, reason: String },
    #[error("cannot snapshot table {table:?}: {reason}")]
    Invalid { table: String, reason: String },
    #[error("restoring table {table:?} failed: {source}")]
    Restore {
        table: String,
        #[source]
        source: TableError,
    },
    #[error("a snapshot is already being written")]
    Busy,
    #[error("the snapshot thread is gone: {0}")]
    WorkerGone(String),
}

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> SnapshotError + '_ {
    move |source| SnapshotError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// One table as a snapshot holds it.
#[derive(Clone, Debug, PartialEq)]
pub struct TableSnapshot {
    pub name: String,
    pub spec: BatchSpec,
    pub capacity: usize,
    /// The held transitions, oldest first.
    pub contents: Batch,
    pub inserted: u64,
    pub sampled: u64,
    /// Sampler and limiter settings (or anything else) the caller wants back on restore.
    pub extra: serde_json::Value,
}

impl TableSnapshot {
    /// Copies `table` (the only step that needs the table's lock).
    pub fn capture(table: &Table, extra: serde_json::Value) -> Self {
        Self {
            name: table.name().to_owned(),
            spec: table.spec(),
            capacity: table.capacity(),
            contents: table.contents(),
            inserted: table.inserted(),
            sampled: table.sampled(),
            extra,
        }
    }

    /// A fresh table holding these contents and counters.
    pub fn restore(&self) -> Result<Table, SnapshotError> {
        self.check()?;
        let mut t = Table::new(self.name.clone(), self.spec, self.capacity);
        t.insert(&self.contents)
            .map_err(|source| SnapshotError::Restore {
                table: self.name.clone(),
                source,
            })?;
        t.set_counters(self.inserted, self.sampled);
        Ok(t)
    }

    /// Checks that the parts agree; every snapshot written or read passes this.
    fn check(&self) -> Result<(), SnapshotError> {
        let invalid = |reason: String| SnapshotError::Invalid {
            table: self.name.clone(),
            reason,
        };
        if self.name.is_empty() {
            return Err(invalid("empty table name".into()));
        }
        if self.capacity == 0 {
            return Err(invalid("capacity 0".into()));
        }
        if self.contents.spec() != self.spec {
            return Err(invalid(format!(
                "contents have dims {:?}, the table {:?}",
                self.contents.spec(),
                self.spec
            )));
        }
        if self.contents.len() > self.capacity {
            return Err(invalid(format!(
                "{} transitions in a table of capacity {}",
                self.contents.len(),
                self.capacity
            )));
        }
        self.contents.validate().map_err(|e| invalid(e.0))?;
        if !self.contents.weights.is_empty() {
            return Err(invalid("contents carry sampling weights".into()));
        }
        Ok(())
    }
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct TableMeta {
    name: String,
    spec: BatchSpec,
    capacity: usize,
    inserted: u64,
    sampled: u64,
    rows: u64,
    extra: serde_json::Value,
}

/// Feeds everything written through it into a CRC.
struct HashingWriter<W> {
    inner: W,
    hasher: crc32fast::Hasher,
    written: u64,
}

impl<W: Write> Write for HashingWriter<W> {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.hasher.update(&buf[..n]);
        self.written += n as u64;
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.inner.flush()
    }
}

fn snapshot_name(generation: u64) -> String {
    format!("snapshot-{generation:012}.msnap")
}

fn parse_generation(name: &str) -> Option<u64> {
    let digits = name.strip_prefix("snapshot-")?.strip_suffix(".msnap")?;
    if digits.len() != 12 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// Snapshot files in `dir`, oldest generation first (an absent directory has none).
fn list_snapshots(dir: &Path) -> Result<Vec<(u64, PathBuf)>, SnapshotError> {
    let entries = match fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(io_err(dir)(e)),
    };
    let mut out = Vec::new();
    for entry in entries {
        let entry = entry.map_err(io_err(dir))?;
        if let Some(g) = entry.file_name().to_str().and_then(parse_generation) {
            out.push((g, entry.path()));
        }
    }
    out.sort();
    Ok(out)
}

fn sync_dir(dir: &Path) -> Result<(), SnapshotError> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io_err(dir))
}

/// Writes a snapshot of `tables` covering WAL seqs up to `covered_seq`, durably and
/// atomically, then prunes all but the newest [`KEEP_SNAPSHOTS`]. One writer per directory
/// at a time (the [`Snapshotter`] guarantees it).
pub fn write_snapshot(
    dir: impl AsRef<Path>,
    covered_seq: u64,
    tables: &[TableSnapshot],
) -> Result<PathBuf, SnapshotError> {
    let dir = dir.as_ref();
    let mut names = HashSet::new();
    for t in tables {
        t.check()?;
        if !names.insert(t.name.as_str()) {
            return Err(SnapshotError::Invalid {
                table: t.name.clone(),
                reason: "two tables of that name".into(),
            });
        }
    }
    maxent_core::sac::checkpoint::create_private_dir(dir).map_err(io_err(dir))?;
    let existing = list_snapshots(dir)?;
    let generation = existing.last().map_or(1, |(g, _)| g + 1);
    let path = dir.join(snapshot_name(generation));
    let tmp = dir.join(format!("{}.tmp", snapshot_name(generation)));

    let write = || -> io::Result<()> {
        // A stale temporary file (a crash mid-write) goes first; the new one is created
        // exclusively (never through a link planted at the name) and private.
        match fs::remove_file(&tmp) {
            Err(e) if e.kind() != io::ErrorKind::NotFound => return Err(e),
            _ => {}
        }
        let file = {
            use std::os::unix::fs::OpenOptionsExt;
            fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .mode(0o600)
                .open(&tmp)?
        };
        let mut w = BufWriter::with_capacity(
            1 << 20,
            HashingWriter {
                inner: file,
                hasher: crc32fast::Hasher::new(),
                written: 0,
            },
        );
        w.write_all(MAGIC)?;
        w.write_all(&covered_seq.to_le_bytes())?;
        let n = u32::try_from(tables.len())
            .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "too many tables"))?;
        w.write_all(&n.to_le_bytes())?;
        for t in tables {
            let meta = serde_json::to_vec(&TableMeta {
                name: t.name.clone(),
                spec: t.spec,
                capacity: t.capacity,
                inserted: t.inserted,
                sampled: t.sampled,
                rows: t.contents.len() as u64,
                extra: t.extra.clone(),
            })?;
            if meta.len() > MAX_META_BYTES {
                return Err(io::Error::new(
                    io::ErrorKind::InvalidInput,
                    format!(
                        "table {:?}: settings take over {MAX_META_BYTES} bytes",
                        t.name
                    ),
                ));
            }
            w.write_all(&(meta.len() as u32).to_le_bytes())?;
            w.write_all(&meta)?;
            w.write_all(&(encoded_batch_len(&t.contents) as u64).to_le_bytes())?;
            encode_batch(&mut w, &t.contents)?;
        }
        let hw = w.into_inner().map_err(|e| e.into_error())?;
        let (mut file, crc, body_len) = (hw.inner, hw.hasher.finalize(), hw.written);
        file.write_all(&body_len.to_le_bytes())?;
        file.write_all(&crc.to_le_bytes())?;
        file.write_all(END_MAGIC)?;
        file.sync_all()
    };
    if let Err(e) = write() {
        let _ = fs::remove_file(&tmp);
        return Err(io_err(&tmp)(e));
    }
    fs::rename(&tmp, &path).map_err(io_err(&path))?;
    sync_dir(dir)?;

    // Prune: older snapshots beyond the newest KEEP_SNAPSHOTS, and temp files of writes that
    // never finished.
    let mut all = existing;
    all.push((generation, path.clone()));
    let cut = all.len().saturating_sub(KEEP_SNAPSHOTS);
    for (_, old) in &all[..cut] {
        if let Err(e) = fs::remove_file(old) {
            tracing::warn!(path = %old.display(), "could not prune old snapshot: {e}");
        }
    }
    if let Ok(entries) = fs::read_dir(dir) {
        for entry in entries.flatten() {
            let name = entry.file_name();
            let stale = name
                .to_str()
                .and_then(|n| n.strip_suffix(".tmp"))
                .and_then(parse_generation)
                .is_some_and(|g| g < generation);
            if stale {
                let _ = fs::remove_file(entry.path());
            }
        }
    }
    Ok(path)
}

/// Reads and fully checks one snapshot file.
pub fn read_snapshot(path: impl AsRef<Path>) -> Result<(u64, Vec<TableSnapshot>), SnapshotError> {
    let path = path.as_ref();
    let bytes = fs::read(path).map_err(io_err(path))?;
    decode_snapshot(&bytes).map_err(|reason| SnapshotError::Corrupt {
        path: path.to_path_buf(),
        reason,
    })
}

fn decode_snapshot(bytes: &[u8]) -> Result<(u64, Vec<TableSnapshot>), String> {
    if bytes.len() < HEADER_BYTES + TRAILER_BYTES {
        return Err(format!(
            "{} bytes, shorter than header and trailer",
            bytes.len()
        ));
    }
    let body_end = bytes.len() - TRAILER_BYTES;
    let mut trailer = Reader::new(&bytes[body_end..]);
    let de = |e: DecodeError| e.to_string();
    let body_len = trailer.u64("trailer body length").map_err(de)?;
    let stored = trailer.u32("trailer checksum").map_err(de)?;
    if trailer.take(8, "end magic").map_err(de)? != END_MAGIC {
        return Err("no end marker (partial write?)".into());
    }
    if body_len != body_end as u64 {
        return Err(format!(
            "trailer says {body_len} body bytes, the file has {body_end}"
        ));
    }
    let computed = crc32fast::hash(&bytes[..body_end]);
    if stored != computed {
        return Err(format!(
            "checksum mismatch: stored {stored:#010x}, computed {computed:#010x}"
        ));
    }
    let mut r = Reader::new(&bytes[..body_end]);
    if r.take(8, "magic").map_err(de)? != MAGIC {
        return Err("not a maxent snapshot (wrong magic)".into());
    }
    let covered_seq = r.u64("covered_seq").map_err(de)?;
    let n = r.u32("table count").map_err(de)?;
    let mut tables = Vec::new();
    let mut names = HashSet::new();
    for i in 0..n {
        let meta_len = r.u32("meta length").map_err(de)? as usize;
        if meta_len > MAX_META_BYTES {
            return Err(format!("table {i}: meta of {meta_len} bytes"));
        }
        let meta: TableMeta = serde_json::from_slice(r.take(meta_len, "meta").map_err(de)?)
            .map_err(|e| format!("table {i}: bad meta: {e}"))?;
        let batch_len = r.u64("batch length").map_err(de)?;
        let start = r.pos();
        let contents = read_batch(&mut r).map_err(|e| format!("table {:?}: {e}", meta.name))?;
        if (r.pos() - start) as u64 != batch_len {
            return Err(format!(
                "table {:?}: batch took {} bytes, header says {batch_len}",
                meta.name,
                r.pos() - start
            ));
        }
        if contents.len() as u64 != meta.rows {
            return Err(format!(
                "table {:?}: {} rows, meta says {}",
                meta.name,
                contents.len(),
                meta.rows
            ));
        }
        let t = TableSnapshot {
            name: meta.name,
            spec: meta.spec,
            capacity: meta.capacity,
            contents,
            inserted: meta.inserted,
            sampled: meta.sampled,
            extra: meta.extra,
        };
        t.check().map_err(|e| e.to_string())?;
        if !names.insert(t.name.clone()) {
            return Err(format!("table {:?} appears twice", t.name));
        }
        tables.push(t);
    }
    if r.remaining() != 0 {
        return Err(format!("{} bytes after the last table", r.remaining()));
    }
    Ok((covered_seq, tables))
}

/// A snapshot read back.
#[derive(Debug)]
pub struct LoadedSnapshot {
    pub path: PathBuf,
    pub covered_seq: u64,
    pub tables: Vec<TableSnapshot>,
}

/// A newer snapshot that was passed over, and why.
#[derive(Debug)]
pub struct SkippedSnapshot {
    pub path: PathBuf,
    pub reason: String,
}

/// What [`load_latest_report`] found.
#[derive(Debug, Default)]
pub struct SnapshotLoad {
    pub loaded: Option<LoadedSnapshot>,
    /// Damaged snapshots newer than the one loaded, newest first.
    pub skipped: Vec<SkippedSnapshot>,
}

/// The newest snapshot in `dir` that checks out, with every damaged newer one reported.
/// `loaded` is `None` when there is no (valid) snapshot; damage is never an `Err`, a failure
/// to read the directory or a file is.
pub fn load_latest_report(dir: impl AsRef<Path>) -> Result<SnapshotLoad, SnapshotError> {
    let mut out = SnapshotLoad::default();
    for (_, path) in list_snapshots(dir.as_ref())?.into_iter().rev() {
        match read_snapshot(&path) {
            Ok((covered_seq, tables)) => {
                out.loaded = Some(LoadedSnapshot {
                    path,
                    covered_seq,
                    tables,
                });
                break;
            }
            Err(SnapshotError::Corrupt { path, reason }) => {
                tracing::warn!(path = %path.display(), "skipping damaged snapshot: {reason}");
                out.skipped.push(SkippedSnapshot { path, reason });
            }
            Err(e) => return Err(e),
        }
    }
    Ok(out)
}

/// The newest valid snapshot in `dir` as `(covered_seq, tables)`; damaged newer ones are
/// skipped with a warning (see [`load_latest_report`] to get them).
pub fn load_latest(
    dir: impl AsRef<Path>,
) -> Result<Option<(u64, Vec<TableSnapshot>)>, SnapshotError> {
    Ok(load_latest_report(dir)?
        .loaded
        .map(|l| (l.covered_seq, l.tables)))
}

/// The seq from which the WAL must be kept so that every snapshot kept in `dir` can still be
/// restored: the smallest `covered_seq` among them, plus one (1 when there is none). Pass it
/// to `Wal::truncate_before`. Reads only the snapshot headers.
pub fn wal_truncation_point(dir: impl AsRef<Path>) -> Result<u64, SnapshotError> {
    let mut min: Option<u64> = None;
    for (_, path) in list_snapshots(dir.as_ref())? {
        let mut head = [0u8; HEADER_BYTES];
        let read = File::open(&path).and_then(|mut f| io::Read::read_exact(&mut f, &mut head));
        match read {
            Ok(()) if &head[..8] == MAGIC => {
                let mut s = [0u8; 8];
                s.copy_from_slice(&head[8..16]);
                let c = u64::from_le_bytes(s);
                min = Some(min.map_or(c, |m| m.min(c)));
            }
            Ok(()) => {}
            Err(e) if e.kind() == io::ErrorKind::UnexpectedEof => {}
            Err(e) => return Err(io_err(&path)(e)),
        }
    }
    Ok(min.map_or(1, |m| m + 1))
}

// ---------------------------------------------------------------------------------------------
// Background writer

/// A finished background snapshot.
#[derive(Clone, Debug)]
pub struct SnapshotDone {
    pub path: PathBuf,
    pub covered_seq: u64,
    pub bytes: u64,
    /// Encoding, checksum, write, fsync and rename.
    pub write_time: Duration,
    /// Pass to `Wal::truncate_before` (see [`wal_truncation_point`]).
    pub wal_keep_from: u64,
}

#[derive(Default)]
struct SnapState {
    job: Option<(u64, Vec<TableSnapshot>)>,
    running: bool,
    outcome: Option<Result<SnapshotDone, SnapshotError>>,
    shutdown: bool,
}

struct SnapShared {
    dir: PathBuf,
    state: Mutex<SnapState>,
    cv: Condvar,
}

fn lock(m: &Mutex<SnapState>) -> MutexGuard<'_, SnapState> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Writes snapshots on a thread of its own, one at a time, from tables the caller already
/// copied (with [`TableSnapshot::capture`] under each table's lock).
pub struct Snapshotter {
    shared: Arc<SnapShared>,
    thread: Option<JoinHandle<()>>,
}

impl Snapshotter {
    /// Starts the writer thread for snapshots in `dir` (created if needed).
    pub fn new(dir: impl Into<PathBuf>) -> Result<Self, SnapshotError> {
        let dir = dir.into();
        maxent_core::sac::checkpoint::create_private_dir(&dir).map_err(io_err(&dir))?;
        let shared = Arc::new(SnapShared {
            dir,
            state: Mutex::new(SnapState::default()),
            cv: Condvar::new(),
        });
        let worker = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("maxent-snapshot".into())
            .spawn(move || run_worker(&worker))
            .map_err(io_err(&shared.dir))?;
        Ok(Self {
            shared,
            thread: Some(thread),
        })
    }

    /// Whether a snapshot is queued or being written (check before copying the tables).
    pub fn is_busy(&self) -> bool {
        let s = lock(&self.shared.state);
        s.running || s.job.is_some()
    }

    /// Hands `tables` to the writer thread and returns at once; `Busy` while the previous
    /// snapshot is still being written (the caller just tries again later).
    pub fn submit(
        &self,
        covered_seq: u64,
        tables: Vec<TableSnapshot>,
    ) -> Result<(), SnapshotError> {
        let mut s = lock(&self.shared.state);
        if s.shutdown {
            return Err(SnapshotError::WorkerGone("shutting down".into()));
        }
        if s.running || s.job.is_some() {
            return Err(SnapshotError::Busy);
        }
        s.job = Some((covered_seq, tables));
        self.shared.cv.notify_all();
        Ok(())
    }

    /// The outcome of the last finished snapshot, if one finished since the last call.
    pub fn poll(&self) -> Option<Result<SnapshotDone, SnapshotError>> {
        lock(&self.shared.state).outcome.take()
    }

    /// Blocks until no snapshot is queued or being written, then returns as [`poll`].
    ///
    /// [`poll`]: Snapshotter::poll
    pub fn wait(&self) -> Option<Result<SnapshotDone, SnapshotError>> {
        let mut s = lock(&self.shared.state);
        while s.running || s.job.is_some() {
            s = self.shared.cv.wait(s).unwrap_or_else(|e| e.into_inner());
        }
        s.outcome.take()
    }
}

fn run_worker(shared: &SnapShared) {
    loop {
        let (covered_seq, tables) = {
            let mut s = lock(&shared.state);
            loop {
                if let Some(job) = s.job.take() {
                    s.running = true;
                    break job;
                }
                if s.shutdown {
                    return;
                }
                s = shared.cv.wait(s).unwrap_or_else(|e| e.into_inner());
            }
        };
        let start = Instant::now();
        let outcome = write_snapshot(&shared.dir, covered_seq, &tables).and_then(|path| {
            let write_time = start.elapsed();
            let bytes = fs::metadata(&path).map_err(io_err(&path))?.len();
            Ok(SnapshotDone {
                wal_keep_from: wal_truncation_point(&shared.dir)?,
                path,
                covered_seq,
                bytes,
                write_time,
            })
        });
        match &outcome {
            Ok(d) => tracing::info!(
                path = %d.path.display(),
                covered_seq,
                bytes = d.bytes,
                ms = d.write_time.as_millis() as u64,
                "snapshot written"
            ),
            Err(e) => tracing::error!("snapshot failed: {e}"),
        }
        drop(tables);
        let mut s = lock(&shared.state);
        s.running = false;
        s.outcome = Some(outcome);
        shared.cv.notify_all();
    }
}

impl Drop for Snapshotter {
    /// Finishes a queued or running snapshot, then stops the thread.
    fn drop(&mut self) {
        lock(&self.shared.state).shutdown = true;
        self.shared.cv.notify_all();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::tmpdir;
    use maxent_core::batch::Transition;

    fn spec() -> BatchSpec {
        BatchSpec {
            obs_dim: 3,
            act_dim: 1,
        }
    }

    fn table(name: &str, n: usize, cap: usize) -> Table {
        let mut t = Table::new(name, spec(), cap);
        let mut b = Batch::with_capacity(spec(), n);
        for i in 0..n {
            b.push(&Transition {
                obs: vec![i as f32, 1.0, 2.0],
                action: vec![0.5],
                reward: -(i as f32),
                next_obs: vec![i as f32 + 1.0, 1.0, 2.0],
                terminated: i % 7 == 0,
                truncated: i % 5 == 0,
                actor_id: (i % 3) as u32,
                episode_id: (i / 10) as u64,
                policy_version: i as u64,
            });
        }
        t.insert(&b).unwrap();
        t
    }

    #[test]
    fn write_read_round_trip_and_restore() {
        let dir = tmpdir("snap", "rt");
        let mut a = table("a", 50, 40);
        a.set_counters(50, 123);
        let snaps = vec![
            TableSnapshot::capture(&a, serde_json::json!({"sampler": "uniform", "min": 10})),
            TableSnapshot::capture(&table("b", 3, 10), serde_json::Value::Null),
        ];
        let path = write_snapshot(&dir, 77, &snaps).unwrap();
        let (covered, back) = read_snapshot(&path).unwrap();
        assert_eq!(covered, 77);
        assert_eq!(back, snaps);
        let t = back[0].restore().unwrap();
        assert_eq!(t.contents(), a.contents());
        assert_eq!((t.inserted(), t.sampled(), t.len()), (50, 123, 40));
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn every_truncation_and_byte_flip_is_detected() {
        let dir = tmpdir("snap", "flip");
        let snaps = vec![TableSnapshot::capture(
            &table("a", 5, 8),
            serde_json::json!(1),
        )];
        let path = write_snapshot(&dir, 5, &snaps).unwrap();
        let bytes = fs::read(&path).unwrap();
        for cut in 0..bytes.len() {
            assert!(decode_snapshot(&bytes[..cut]).is_err(), "cut at {cut}");
        }
        for i in 0..bytes.len() {
            let mut b = bytes.clone();
            b[i] ^= 0x10;
            assert!(decode_snapshot(&b).is_err(), "flip at {i}");
        }
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn rejects_inconsistent_snapshots_before_writing() {
        let dir = tmpdir("snap", "bad");
        let mut s = TableSnapshot::capture(&table("a", 5, 8), serde_json::Value::Null);
        s.capacity = 4;
        assert!(matches!(
            write_snapshot(&dir, 1, &[s.clone()]),
            Err(SnapshotError::Invalid { .. })
        ));
        s.capacity = 0;
        assert!(s.restore().is_err());
        let ok = TableSnapshot::capture(&table("a", 5, 8), serde_json::Value::Null);
        assert!(write_snapshot(&dir, 1, &[ok.clone(), ok]).is_err());
        assert!(list_snapshots(&dir).unwrap().is_empty());
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn keeps_two_and_reports_truncation_point() {
        let dir = tmpdir("snap", "prune");
        assert_eq!(wal_truncation_point(&dir).unwrap(), 1);
        assert!(load_latest(&dir).unwrap().is_none());
        let s = vec![TableSnapshot::capture(
            &table("a", 2, 4),
            serde_json::Value::Null,
        )];
        for covered in [10, 20, 30, 40] {
            write_snapshot(&dir, covered, &s).unwrap();
        }
        let left = list_snapshots(&dir).unwrap();
        assert_eq!(left.iter().map(|(g, _)| *g).collect::<Vec<_>>(), vec![3, 4]);
        assert_eq!(wal_truncation_point(&dir).unwrap(), 31);
        assert_eq!(load_latest(&dir).unwrap().unwrap().0, 40);
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn snapshotter_writes_in_background_and_says_busy() {
        let dir = tmpdir("snap", "bg");
        let snap = Snapshotter::new(&dir).unwrap();
        let s = vec![TableSnapshot::capture(
            &table("a", 1000, 1000),
            serde_json::Value::Null,
        )];
        snap.submit(9, s.clone()).unwrap();
        // Either still busy or already done; never two at once.
        match snap.submit(10, s.clone()) {
            Ok(()) | Err(SnapshotError::Busy) => {}
            Err(e) => panic!("unexpected {e}"),
        }
        let done = snap.wait().unwrap().unwrap();
        assert!(done.covered_seq == 9 || done.covered_seq == 10);
        assert!(!snap.is_busy());
        snap.submit(11, s).unwrap();
        drop(snap); // finishes the queued write
        assert_eq!(load_latest(&dir).unwrap().unwrap().0, 11);
        let _ = fs::remove_dir_all(&dir);
    }
}
