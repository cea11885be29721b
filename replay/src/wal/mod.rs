//! The replay service's write-ahead log: every acknowledged insert is in it, fsynced, before
//! the ack.
//!
//! The log is a directory of numbered segment files, `wal-<first seq, 20 digits>.log`, each
//! starting with a 20-byte header and then framed records:
//!
//! ```text
//! segment header  "MXWALSG1" (8) | first_seq u64 | crc32 of the previous 16 bytes u32
//! record          magic u32 = 0x4D58_5752 | payload_len u32 | crc32 u32 | seq u64 | payload
//!                 the crc covers magic, payload_len, seq and payload
//! payload         name_len u32 | table name (UTF-8) | sampled u64 | batch (see `encode_batch`)
//!                 [ producer tag: 0x5044_5231 u32 | id_len u32 | id (UTF-8) | epoch u64 | seq u64 ]
//! ```
//!
//! The producer tag is there only for inserts a producer tagged (exactly-once inserts, see
//! [`crate::producers`]); logs written before it existed read unchanged.
//!
//! A record is "insert this batch into the table, and count `sampled` more samples from it":
//! inserts log their batch ([`Wal::append`]); samplers log how many transitions they drew
//! ([`Wal::log_sampled`], an empty batch, not waited for), so the rate limiter's counters come
//! back exactly too, up to the last group commit. [`WalRecord::apply`] replays one.
//!
//! All integers are little-endian. Sequence numbers start at 1 and are consecutive inside a
//! segment; a segment rolls once it would pass `WalOptions::segment_bytes`.
//!
//! **Group commit.** [`Wal::append`] returns only once its record is durable. Appenders queue
//! their encoded records under a short lock; whichever waiting appender finds no write in
//! flight becomes the leader, writes everything queued with one `write` and one `fdatasync`,
//! and wakes the others. While it syncs, new records queue up for the next leader, so one
//! fsync covers many appends and throughput grows with the number of concurrent appenders
//! (measured with `bench_append_throughput` in `tests/durability.rs`, 256-transition Pendulum
//! batches on the 2-vCPU dev machine: 0.54 M transitions/s from 1 thread, 1.5 M from 4, 2.4 M
//! from 16 at about 8 appends per fsync).
//! Segments are filled with zeros ahead of use by a background thread (with `sync` only), so a
//! sync writes data and no new file size; see `prealloc.rs` for what that saves.
//! If a write or sync ever fails the log stops accepting appends (the file's state is then
//! unknown) and every waiter gets the error: nothing is acknowledged that might be lost.
//!
//! **Ordering with a table.** For snapshots to line up with the log, a table must apply its
//! inserts in sequence order. Encode with [`Wal::prepare`] outside any lock, then, holding the
//! table's lock, [`Wal::submit`] (assigns the seq; cheap) and insert into the table; release
//! the lock and [`Wal::wait_durable`] before acknowledging. A snapshot that copies its tables
//! while holding their locks then covers exactly the seqs below [`Wal::next_seq`] read under
//! those locks. Validate a batch against the table before submitting it, so that every logged
//! record replays.
//!
//! **Recovery.** [`Wal::open`] scans every segment, checks each header and record (magic,
//! length, checksum, consecutive seq, decodable payload) and hands back the records after
//! `WalOptions::recover_after`. Zeros from a record boundary to the end of a file are a
//! segment's unused zero-filled end: that segment ends there and the next one is read. Any
//! other bad byte ends the log: the segment is truncated
//! there (so new appends follow valid data), later segments are renamed aside with a
//! `.corrupt` suffix, and a [`TailReport`] says which file, at which offset, and why. A torn or
//! corrupt tail is never an error and never a panic.
//!
//! **Files.**
//!
//! | file | what it holds |
//! |---|---|
//! | `format.rs` | the bytes on disk: segment names and headers, record framing, payloads |
//! | `prealloc.rs` | the background thread filling the next segment with zeros |
//! | `recovery.rs` | reading the segments back on open and cutting off a torn or corrupt tail |
//! | `writer.rs` | [`Wal`]: appends with group commit, segment rolling, truncation |
//!
//! The batch inside a payload is written by the crate's batch codec (`crate::codec`), which
//! snapshots use too; its functions are re-exported here.

use std::fs::File;
use std::io;
use std::path::{Path, PathBuf};

mod format;
mod prealloc;
mod recovery;
mod writer;

pub use crate::codec::{decode_batch, encode_batch, encoded_batch_len, DecodeError};
pub use format::decode_payload;
pub use recovery::{Recovery, TailReason, TailReport, WalRecord};
pub use writer::{PreparedRecord, Wal, WalStats};

/// Segments roll when they would pass this size, unless configured otherwise.
pub const DEFAULT_SEGMENT_BYTES: u64 = 64 << 20;
/// The largest record payload accepted (and believed when read back).
pub const MAX_RECORD_BYTES: usize = 256 << 20;
/// The longest table name accepted, in bytes.
pub const MAX_TABLE_NAME_BYTES: usize = 1024;

/// How the log behaves.
#[derive(Clone, Debug)]
pub struct WalOptions {
    /// A segment rolls once the next record would make it larger than this
    /// (default [`DEFAULT_SEGMENT_BYTES`]). A record larger than the limit gets a segment alone.
    pub segment_bytes: u64,
    /// `fdatasync` before an append returns (default `true`). `false` only for tests and
    /// benchmarks: records then reach the OS but an ack is not durable across a power loss.
    pub sync: bool,
    /// On open, hand back only records with `seq > recover_after` (the `covered_seq` of the
    /// snapshot being restored); `None` hands back all. New seqs start above it too, so always
    /// pass the snapshot's `covered_seq` when one was restored: if the log lost its tail, new
    /// records must not reuse seqs the snapshot already covers.
    pub recover_after: Option<u64>,
}

impl Default for WalOptions {
    fn default() -> Self {
        Self {
            segment_bytes: DEFAULT_SEGMENT_BYTES,
            sync: true,
            recover_after: None,
        }
    }
}

/// Errors from the write-ahead log.
#[derive(Debug, thiserror::Error)]
pub enum WalError {
    #[error("WAL I/O failed on {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("not logging a batch for table {table:?}: {reason}")]
    InvalidBatch { table: String, reason: String },
    #[error("table name of {len} bytes is empty or longer than {max} bytes")]
    BadTableName { len: usize, max: usize },
    #[error("record payload of {size} bytes exceeds the {max}-byte limit")]
    TooLarge { size: usize, max: usize },
    #[error("the WAL failed earlier and accepts no more appends: {0}")]
    Failed(String),
    #[error("sequence number {seq} was never issued (the next is {next})")]
    UnknownSeq { seq: u64, next: u64 },
}

/// Turns an I/O error on `path` into a [`WalError::Io`].
fn io_err(path: &Path) -> impl FnOnce(io::Error) -> WalError + '_ {
    move |source| WalError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// fsyncs the directory `dir`, so that files created, renamed or removed in it stay so.
fn sync_dir(dir: &Path) -> Result<(), WalError> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io_err(dir))
}
