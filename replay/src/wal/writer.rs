//! [`Wal`], the group-commit log writer: appenders queue encoded records, one of them at a time
//! leads a write of everything queued with a single `fdatasync`, segments roll at
//! `segment_bytes`, and covered segments are deleted once a snapshot makes them redundant.

use std::collections::VecDeque;
use std::fmt;
use std::fs::{self, File, OpenOptions};
use std::io::{self, Write};
use std::os::unix::fs::FileExt;
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Condvar, Mutex, MutexGuard};

use maxent_core::batch::Batch;

use super::format::{
    encode_producer, encoded_producer_len, segment_header, segment_name, RECORD_HEADER_BYTES,
    RECORD_MAGIC, SEGMENT_HEADER_BYTES,
};
use super::prealloc::{Preallocator, Prepared};
use super::recovery::{recover, Recovery, WalRecord};
use super::{io_err, sync_dir, WalError, WalOptions, MAX_RECORD_BYTES, MAX_TABLE_NAME_BYTES};
use crate::codec::{encode_batch, encoded_batch_len};
use crate::producers::ProducerTag;

/// Counters since open.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WalStats {
    pub appends: u64,
    pub transitions: u64,
    /// Leader write rounds; with `sync` each is one `fdatasync`.
    pub syncs: u64,
    pub bytes_written: u64,
    pub segments_created: u64,
    /// Of `segments_created`, those that were zero-filled ahead of use.
    pub segments_preallocated: u64,
}

/// A closed segment: no longer written, deletable once a snapshot covers it.
#[derive(Debug)]
struct ClosedSegment {
    path: PathBuf,
    /// One past its last record's seq.
    end_seq: u64,
}

/// The segment appends go to.
#[derive(Debug)]
struct Active {
    file: File,
    path: PathBuf,
    first_seq: u64,
    /// Bytes of header and records; writes go at this offset.
    size: u64,
    records: u64,
    /// The file already extends past `size` with zeros (see [`super::prealloc`]).
    preallocated: bool,
}

impl Active {
    fn create(dir: &Path, first_seq: u64, sync: bool) -> Result<Self, WalError> {
        let path = dir.join(segment_name(first_seq));
        let mut file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .mode(0o600)
            .open(&path)
            .map_err(io_err(&path))?;
        file.write_all(&segment_header(first_seq))
            .map_err(io_err(&path))?;
        if sync {
            file.sync_all().map_err(io_err(&path))?;
            sync_dir(dir)?;
        }
        Ok(Self::fresh(file, path, first_seq, false))
    }

    /// A segment holding only its header.
    fn fresh(file: File, path: PathBuf, first_seq: u64, preallocated: bool) -> Self {
        Self {
            file,
            path,
            first_seq,
            size: SEGMENT_HEADER_BYTES as u64,
            records: 0,
            preallocated,
        }
    }

    /// Makes the zero-filled file `p` the segment starting at `first_seq`: writes and syncs
    /// the header first, then renames the file to its segment name, so a segment file never
    /// lacks a valid header.
    fn from_prepared(dir: &Path, p: Prepared, first_seq: u64) -> Result<Self, WalError> {
        let Prepared { file, path: tmp } = p;
        file.write_all_at(&segment_header(first_seq), 0)
            .map_err(io_err(&tmp))?;
        file.sync_data().map_err(io_err(&tmp))?;
        let path = dir.join(segment_name(first_seq));
        fs::rename(&tmp, &path).map_err(io_err(&tmp))?;
        sync_dir(dir)?;
        Ok(Self::fresh(file, path, first_seq, true))
    }

    fn reopen(path: PathBuf, first_seq: u64, size: u64, records: u64) -> Result<Self, WalError> {
        let file = OpenOptions::new()
            .write(true)
            .open(&path)
            .map_err(io_err(&path))?;
        let len = file.metadata().map_err(io_err(&path))?.len();
        Ok(Self {
            file,
            path,
            first_seq,
            size,
            records,
            preallocated: len > size,
        })
    }

    fn write(&mut self, bytes: &[u8]) -> Result<(), WalError> {
        self.file
            .write_all_at(bytes, self.size)
            .map_err(io_err(&self.path))?;
        self.size += bytes.len() as u64;
        Ok(())
    }
}

struct Io {
    active: Active,
    wbuf: Vec<u8>,
    /// Bytes per group commit, a moving average (each new group weighs 1/8, the first sets
    /// it): whether zero-filled segments pay (see [`PREALLOC_MAX_GROUP_BYTES`]).
    recent_group_bytes: u64,
}

struct Shared {
    next_seq: u64,
    /// Encoded records waiting for a leader, in seq order.
    pending: VecDeque<(u64, Vec<u8>)>,
    /// Every seq below this is durable.
    durable_next: u64,
    leading: bool,
    failed: Option<String>,
}

/// A record encoded by [`Wal::prepare`], ready for [`Wal::submit`].
pub struct PreparedRecord {
    /// Header space (filled on submit) followed by the payload.
    buf: Vec<u8>,
    payload_crc: crc32fast::Hasher,
    transitions: usize,
}

impl PreparedRecord {
    /// Bytes the framed record takes on disk.
    pub fn len(&self) -> usize {
        self.buf.len()
    }
    pub fn is_empty(&self) -> bool {
        self.buf.is_empty()
    }
}

/// The write-ahead log. `Sync`: share it by `Arc` between every inserting thread.
pub struct Wal {
    dir: PathBuf,
    opts: WalOptions,
    shared: Mutex<Shared>,
    wake: Condvar,
    io: Mutex<Io>,
    closed: Mutex<Vec<ClosedSegment>>,
    appends: AtomicU64,
    transitions: AtomicU64,
    syncs: AtomicU64,
    bytes_written: AtomicU64,
    segments_created: AtomicU64,
    segments_preallocated: AtomicU64,
    /// Prepares the next segment in the background (only when `opts.sync`).
    prealloc: Option<Preallocator>,
}

/// A segment holding at least this many bytes (or a quarter of `segment_bytes`, if smaller)
/// has the next one prepared: a log that is written at all gets it in time, one that holds a
/// few records (a test, an idle service) never writes the zeros.
const PREALLOC_AFTER_BYTES: u64 = 1 << 20;

/// Zero-filled segments are asked for only while recent group commits average at most this
/// many bytes. A small group's sync is dominated by the journal commit that a growing file
/// costs, which the zeros save; a large one's by its data, and there the zeros are just more
/// to write. Measured with `maxent bench replay` (1024-transition inserts, ~55 kB each; see
/// bench/README.md): groups of 55 kB (one writer) to ~370 kB (16 gRPC writers) gained or
/// broke even with zero-filled segments; groups of ~890 kB (16 shm writers) ran 16% faster
/// without them (medians of five interleaved runs).
const PREALLOC_MAX_GROUP_BYTES: u64 = 512 << 10;

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Wal {
    /// Opens (creating if needed) the log in `dir`, recovers it and readies it for appends.
    pub fn open(dir: impl AsRef<Path>, opts: WalOptions) -> Result<(Wal, Recovery), WalError> {
        let mut records = Vec::new();
        let (wal, mut rec) = Self::open_with(dir, opts, |r| records.push(r))?;
        rec.records = records;
        Ok((wal, rec))
    }

    /// As [`Wal::open`], but hands each recovered record to `on_record` as it is read instead
    /// of collecting them (`Recovery::records` comes back empty), for logs larger than memory.
    pub fn open_with(
        dir: impl AsRef<Path>,
        opts: WalOptions,
        on_record: impl FnMut(WalRecord),
    ) -> Result<(Wal, Recovery), WalError> {
        let dir = dir.as_ref().to_path_buf();
        maxent_core::sac::checkpoint::create_private_dir(&dir).map_err(io_err(&dir))?;
        let after = opts.recover_after.unwrap_or(0);
        let (valid, mut recovery) = recover(&dir, after, on_record)?;

        // Pick up where the valid data ends.
        let log_next = valid.last().map_or(1, |v| v.2);
        let next_seq = log_next.max(after + 1);
        recovery.next_seq = next_seq;
        let reuse_last = valid
            .last()
            .is_some_and(|&(_, _, end, size, _)| end == next_seq && size < opts.segment_bytes);
        let mut closed = Vec::new();
        let mut active = None;
        let n_valid = valid.len();
        for (k, (path, first, end, size, count)) in valid.into_iter().enumerate() {
            if k + 1 == n_valid && reuse_last {
                active = Some(Active::reopen(path, first, size, count)?);
            } else {
                closed.push(ClosedSegment { path, end_seq: end });
            }
        }
        super::prealloc::remove_leftovers(&dir).map_err(io_err(&dir))?;
        let prealloc = if opts.sync {
            Some(Preallocator::start(&dir, opts.segment_bytes).map_err(io_err(&dir))?)
        } else {
            None
        };
        let mut created = 0;
        let active = match active {
            Some(a) => a,
            None => {
                created += 1;
                Active::create(&dir, next_seq, opts.sync)?
            }
        };
        let wal = Wal {
            dir,
            shared: Mutex::new(Shared {
                next_seq,
                pending: VecDeque::new(),
                durable_next: next_seq,
                leading: false,
                failed: None,
            }),
            wake: Condvar::new(),
            io: Mutex::new(Io {
                active,
                wbuf: Vec::new(),
                recent_group_bytes: 0,
            }),
            closed: Mutex::new(closed),
            appends: AtomicU64::new(0),
            transitions: AtomicU64::new(0),
            syncs: AtomicU64::new(0),
            bytes_written: AtomicU64::new(0),
            segments_created: AtomicU64::new(created),
            segments_preallocated: AtomicU64::new(0),
            prealloc,
            opts,
        };
        Ok((wal, recovery))
    }

    /// Logs `batch` for `table` and returns its seq once it is durable.
    pub fn append(&self, table: &str, batch: &Batch) -> Result<u64, WalError> {
        let rec = self.prepare(table, batch)?;
        let seq = self.submit(rec)?;
        self.wait_durable(seq)?;
        Ok(seq)
    }

    /// Logs that `n` transitions were sampled from `table`, without waiting: the record is
    /// durable with the next group commit (any later [`Wal::append`], or [`Wal::sync`]).
    /// Submit it under the table's lock, as inserts are, so snapshots line up.
    pub fn log_sampled(&self, table: &str, n: u64) -> Result<u64, WalError> {
        let rec = self.prepare_sampled(table, n)?;
        self.submit(rec)
    }

    /// Makes every record submitted so far durable.
    pub fn sync(&self) -> Result<(), WalError> {
        let last = self.next_seq() - 1;
        if last == 0 {
            return Ok(());
        }
        self.wait_durable(last)
    }

    /// Validates and encodes an insert record; takes no lock.
    pub fn prepare(&self, table: &str, batch: &Batch) -> Result<PreparedRecord, WalError> {
        self.prepare_record(table, 0, batch, None)
    }

    /// [`Wal::prepare`] with the batch's producer tag in the record (exactly-once inserts).
    pub fn prepare_tagged(
        &self,
        table: &str,
        batch: &Batch,
        producer: Option<&ProducerTag>,
    ) -> Result<PreparedRecord, WalError> {
        self.prepare_record(table, 0, batch, producer)
    }

    /// Encodes a sample-count record; takes no lock.
    pub fn prepare_sampled(&self, table: &str, n: u64) -> Result<PreparedRecord, WalError> {
        self.prepare_record(table, n, &Batch::default(), None)
    }

    fn prepare_record(
        &self,
        table: &str,
        sampled: u64,
        batch: &Batch,
        producer: Option<&ProducerTag>,
    ) -> Result<PreparedRecord, WalError> {
        if table.is_empty() || table.len() > MAX_TABLE_NAME_BYTES {
            return Err(WalError::BadTableName {
                len: table.len(),
                max: MAX_TABLE_NAME_BYTES,
            });
        }
        let invalid = |reason: String| WalError::InvalidBatch {
            table: table.to_owned(),
            reason,
        };
        batch.validate().map_err(|e| invalid(e.0))?;
        if !batch.weights.is_empty() && batch.weights.len() != batch.len() {
            return Err(invalid(format!(
                "{} weights for {} transitions",
                batch.weights.len(),
                batch.len()
            )));
        }
        if let Some(tag) = producer {
            tag.validate().map_err(invalid)?;
        }
        let payload_len = 4
            + table.len()
            + 8
            + encoded_batch_len(batch)
            + producer.map_or(0, encoded_producer_len);
        if payload_len > MAX_RECORD_BYTES {
            return Err(WalError::TooLarge {
                size: payload_len,
                max: MAX_RECORD_BYTES,
            });
        }
        let mut buf = Vec::with_capacity(RECORD_HEADER_BYTES + payload_len);
        buf.extend_from_slice(&RECORD_MAGIC.to_le_bytes());
        buf.extend_from_slice(&(payload_len as u32).to_le_bytes());
        buf.extend_from_slice(&[0u8; 12]); // crc and seq, filled on submit
        buf.extend_from_slice(&(table.len() as u32).to_le_bytes());
        buf.extend_from_slice(table.as_bytes());
        buf.extend_from_slice(&sampled.to_le_bytes());
        encode_batch(&mut buf, batch).map_err(|e| invalid(e.to_string()))?;
        if let Some(tag) = producer {
            encode_producer(&mut buf, tag);
        }
        debug_assert_eq!(buf.len(), RECORD_HEADER_BYTES + payload_len);
        let mut payload_crc = crc32fast::Hasher::new();
        payload_crc.update(&buf[RECORD_HEADER_BYTES..]);
        Ok(PreparedRecord {
            buf,
            payload_crc,
            transitions: batch.len(),
        })
    }

    /// Gives `rec` its seq and queues it for the next group commit. Cheap (no I/O), so it can
    /// run under a table's lock to keep the table's order equal to the log's. The record is
    /// durable only once [`Wal::wait_durable`] returns for its seq.
    pub fn submit(&self, rec: PreparedRecord) -> Result<u64, WalError> {
        let mut s = lock(&self.shared);
        if let Some(e) = &s.failed {
            return Err(WalError::Failed(e.clone()));
        }
        let seq = s.next_seq;
        s.next_seq += 1;
        let mut buf = rec.buf;
        buf[12..20].copy_from_slice(&seq.to_le_bytes());
        let mut h = crc32fast::Hasher::new();
        h.update(&buf[..8]);
        h.update(&buf[12..20]);
        h.combine(&rec.payload_crc);
        buf[8..12].copy_from_slice(&h.finalize().to_le_bytes());
        s.pending.push_back((seq, buf));
        drop(s);
        self.appends.fetch_add(1, Ordering::Relaxed);
        self.transitions
            .fetch_add(rec.transitions as u64, Ordering::Relaxed);
        Ok(seq)
    }

    /// Blocks until `seq` is durable, leading a group commit if none is in flight.
    pub fn wait_durable(&self, seq: u64) -> Result<(), WalError> {
        let mut s = lock(&self.shared);
        loop {
            if seq < s.durable_next {
                return Ok(());
            }
            if let Some(e) = &s.failed {
                return Err(WalError::Failed(e.clone()));
            }
            if seq >= s.next_seq {
                return Err(WalError::UnknownSeq {
                    seq,
                    next: s.next_seq,
                });
            }
            if s.leading {
                s = self.wake.wait(s).unwrap_or_else(|e| e.into_inner());
                continue;
            }
            s.leading = true;
            let group: Vec<(u64, Vec<u8>)> = s.pending.drain(..).collect();
            drop(s);
            let result = self.write_group(&group);
            s = lock(&self.shared);
            s.leading = false;
            match result {
                Ok(()) => {
                    if let Some((last, _)) = group.last() {
                        s.durable_next = s.durable_next.max(last + 1);
                    }
                }
                Err(e) => {
                    tracing::error!(wal = %self.dir.display(), "WAL write failed: {e}");
                    s.failed = Some(e.to_string());
                }
            }
            self.wake.notify_all();
        }
    }

    /// Writes one group of records (rolling segments as needed) and syncs it.
    fn write_group(&self, group: &[(u64, Vec<u8>)]) -> Result<(), WalError> {
        let Some((first_seq, _)) = group.first() else {
            return Ok(());
        };
        let mut io = lock(&self.io);
        let Io {
            active,
            wbuf,
            recent_group_bytes,
        } = &mut *io;
        // A segment that grows as it is written (the first one, or one made while no prepared
        // file was ready) gives way to a prepared one as soon as there is one: everything in
        // it is already synced.
        if !active.preallocated
            && active.records > 0
            && self.prealloc.as_ref().is_some_and(|p| p.is_ready())
        {
            self.roll(active, *first_seq)?;
        }
        wbuf.clear();
        let mut written = 0u64;
        let mut in_active = active.records;
        for (seq, rec) in group {
            let would_be = active.size + (wbuf.len() + rec.len()) as u64;
            if in_active > 0 && would_be > self.opts.segment_bytes {
                active.write(wbuf)?;
                written += wbuf.len() as u64;
                wbuf.clear();
                if self.opts.sync {
                    active.file.sync_data().map_err(io_err(&active.path))?;
                }
                active.records = in_active;
                self.roll(active, *seq)?;
                in_active = 0;
            }
            wbuf.extend_from_slice(rec);
            in_active += 1;
        }
        active.write(wbuf)?;
        written += wbuf.len() as u64;
        active.records = in_active;
        if self.opts.sync {
            active.file.sync_data().map_err(io_err(&active.path))?;
        }
        *recent_group_bytes = match *recent_group_bytes {
            0 => written,
            r => r - r / 8 + written / 8,
        };
        if let Some(p) = &self.prealloc {
            let after = PREALLOC_AFTER_BYTES.min(self.opts.segment_bytes / 4);
            if active.size >= after && *recent_group_bytes <= PREALLOC_MAX_GROUP_BYTES {
                p.request();
            }
        }
        if wbuf.capacity() > 4 << 20 {
            *wbuf = Vec::new();
        }
        self.syncs.fetch_add(1, Ordering::Relaxed);
        self.bytes_written.fetch_add(written, Ordering::Relaxed);
        Ok(())
    }

    /// Closes `active` (everything in it written and synced) and starts the segment whose
    /// first record is `seq`: a prepared one if ready, else a new empty file.
    fn roll(&self, active: &mut Active, seq: u64) -> Result<(), WalError> {
        let next = match self.prealloc.as_ref().and_then(|p| p.take()) {
            Some(p) => {
                self.segments_preallocated.fetch_add(1, Ordering::Relaxed);
                Active::from_prepared(&self.dir, p, seq)?
            }
            None => Active::create(&self.dir, seq, self.opts.sync)?,
        };
        self.segments_created.fetch_add(1, Ordering::Relaxed);
        let old = std::mem::replace(active, next);
        lock(&self.closed).push(ClosedSegment {
            path: old.path,
            end_seq: seq,
        });
        Ok(())
    }

    /// Deletes every closed segment whose records all have seqs below `seq`; call it once a
    /// snapshot covering them is durable (with snapshots kept as fallbacks, pass the oldest
    /// kept one's `covered_seq + 1`). The segment being written is never deleted. Returns how
    /// many segments went.
    pub fn truncate_before(&self, seq: u64) -> Result<usize, WalError> {
        let mut closed = lock(&self.closed);
        let mut removed = 0;
        let mut result = Ok(());
        closed.retain(|c| {
            if result.is_err() || c.end_seq > seq {
                return true;
            }
            match fs::remove_file(&c.path) {
                Ok(()) => {
                    removed += 1;
                    false
                }
                Err(e) if e.kind() == io::ErrorKind::NotFound => false,
                Err(e) => {
                    result = Err(WalError::Io {
                        path: c.path.clone(),
                        source: e,
                    });
                    true
                }
            }
        });
        drop(closed);
        if removed > 0 && self.opts.sync {
            sync_dir(&self.dir)?;
        }
        result.map(|()| removed)
    }

    /// The seq the next submitted record gets.
    pub fn next_seq(&self) -> u64 {
        lock(&self.shared).next_seq
    }

    /// The highest seq known durable (0 when none is).
    pub fn durable_seq(&self) -> u64 {
        lock(&self.shared).durable_next - 1
    }

    /// The log's directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The segment files in use, oldest first.
    pub fn segments(&self) -> Vec<PathBuf> {
        let mut out: Vec<PathBuf> = lock(&self.closed).iter().map(|c| c.path.clone()).collect();
        out.push(lock(&self.io).active.path.clone());
        out
    }

    /// The first seq of the segment being written.
    pub fn active_segment_first_seq(&self) -> u64 {
        lock(&self.io).active.first_seq
    }

    /// Counters since open.
    pub fn stats(&self) -> WalStats {
        WalStats {
            appends: self.appends.load(Ordering::Relaxed),
            transitions: self.transitions.load(Ordering::Relaxed),
            syncs: self.syncs.load(Ordering::Relaxed),
            bytes_written: self.bytes_written.load(Ordering::Relaxed),
            segments_created: self.segments_created.load(Ordering::Relaxed),
            segments_preallocated: self.segments_preallocated.load(Ordering::Relaxed),
        }
    }
}

impl Drop for Wal {
    /// Writes out records submitted but never waited for (best effort; none was acknowledged).
    fn drop(&mut self) {
        let s = self.shared.get_mut().unwrap_or_else(|e| e.into_inner());
        if s.failed.is_some() || s.pending.is_empty() {
            return;
        }
        let group: Vec<(u64, Vec<u8>)> = s.pending.drain(..).collect();
        if let Err(e) = self.write_group(&group) {
            tracing::warn!(wal = %self.dir.display(), "WAL flush on close failed: {e}");
        }
    }
}

impl fmt::Debug for Wal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Wal")
            .field("dir", &self.dir)
            .field("opts", &self.opts)
            .field("next_seq", &self.next_seq())
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{batch, tmpdir};

    #[test]
    fn rejects_invalid_batches_and_names_without_logging() {
        let dir = tmpdir("wal", "invalid");
        let (wal, _) = Wal::open(&dir, WalOptions::default()).unwrap();
        let mut b = batch(5, 3, 3, 1);
        assert!(matches!(
            wal.append("", &b),
            Err(WalError::BadTableName { .. })
        ));
        b.reward[0] = f32::NAN;
        assert!(matches!(
            wal.append("t", &b),
            Err(WalError::InvalidBatch { .. })
        ));
        assert_eq!(wal.next_seq(), 1);
        assert!(matches!(
            wal.wait_durable(5),
            Err(WalError::UnknownSeq { .. })
        ));
        drop(wal);
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn submitted_but_unwaited_records_are_flushed_on_drop() {
        let dir = tmpdir("wal", "drop");
        let (wal, _) = Wal::open(&dir, WalOptions::default()).unwrap();
        let b = batch(6, 5, 3, 1);
        let seq = wal.submit(wal.prepare("t", &b).unwrap()).unwrap();
        assert_eq!(seq, 1);
        assert_eq!(wal.durable_seq(), 0);
        drop(wal);
        let (_, rec) = Wal::open(&dir, WalOptions::default()).unwrap();
        assert_eq!(rec.records.len(), 1);
        assert_eq!(rec.records[0].batch, b);
        let _ = fs::remove_dir_all(&dir);
    }
}
