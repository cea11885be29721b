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
//! ```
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
//! `WalOptions::recover_after`. The first bad byte ends the log: the segment is truncated
//! there (so new appends follow valid data), later segments are renamed aside with a
//! `.corrupt` suffix, and a [`TailReport`] says which file, at which offset, and why. A torn or
//! corrupt tail is never an error and never a panic.

use std::collections::VecDeque;
use std::fmt;
use std::fs::{self, File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Condvar, Mutex, MutexGuard};

use maxent_core::batch::Batch;

use crate::table::{Table, TableError};

/// Segments roll when they would pass this size, unless configured otherwise.
pub const DEFAULT_SEGMENT_BYTES: u64 = 64 << 20;
/// The largest record payload accepted (and believed when read back).
pub const MAX_RECORD_BYTES: usize = 256 << 20;
/// The longest table name accepted, in bytes.
pub const MAX_TABLE_NAME_BYTES: usize = 1024;

const SEGMENT_MAGIC: &[u8; 8] = b"MXWALSG1";
const SEGMENT_HEADER_BYTES: usize = 20;
const RECORD_MAGIC: u32 = 0x4D58_5752;
const RECORD_HEADER_BYTES: usize = 20;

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

fn io_err(path: &Path) -> impl FnOnce(io::Error) -> WalError + '_ {
    move |source| WalError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Why decoding bytes from disk failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("{what} needs {need} bytes, only {have} remain")]
    Truncated {
        what: &'static str,
        need: usize,
        have: usize,
    },
    #[error("{0}")]
    Invalid(String),
}

// ---------------------------------------------------------------------------------------------
// Batch codec (shared with snapshots)

/// Writes `batch` as little-endian structure-of-arrays:
///
/// ```text
/// obs_dim u32 | act_dim u32 | len u64 | n_weights u64 (0 or len)
/// obs f32[len*obs_dim] | action f32[len*act_dim] | reward f32[len] | next_obs f32[len*obs_dim]
/// terminated u8[len] (0/1) | truncated u8[len] | actor_id u32[len] | episode_id u64[len]
/// policy_version u64[len] | weights f32[n_weights]
/// ```
///
/// Fails with `InvalidInput` when the arrays disagree in length (see [`Batch::validate`]).
pub fn encode_batch<W: Write>(w: &mut W, b: &Batch) -> io::Result<()> {
    let n = b.len();
    let lengths_ok = b.obs.len() == n * b.obs_dim
        && b.next_obs.len() == n * b.obs_dim
        && b.action.len() == n * b.act_dim
        && b.terminated.len() == n
        && b.truncated.len() == n
        && b.actor_id.len() == n
        && b.episode_id.len() == n
        && b.policy_version.len() == n
        && (b.weights.is_empty() || b.weights.len() == n);
    let dims_ok = u32::try_from(b.obs_dim).is_ok() && u32::try_from(b.act_dim).is_ok();
    if !lengths_ok || !dims_ok {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            "batch arrays disagree in length with each other or the dimensions",
        ));
    }
    w.write_all(&(b.obs_dim as u32).to_le_bytes())?;
    w.write_all(&(b.act_dim as u32).to_le_bytes())?;
    w.write_all(&(n as u64).to_le_bytes())?;
    w.write_all(&(b.weights.len() as u64).to_le_bytes())?;
    put_le(w, &b.obs, |x| x.to_le_bytes())?;
    put_le(w, &b.action, |x| x.to_le_bytes())?;
    put_le(w, &b.reward, |x| x.to_le_bytes())?;
    put_le(w, &b.next_obs, |x| x.to_le_bytes())?;
    put_le(w, &b.terminated, |x| [u8::from(*x)])?;
    put_le(w, &b.truncated, |x| [u8::from(*x)])?;
    put_le(w, &b.actor_id, |x| x.to_le_bytes())?;
    put_le(w, &b.episode_id, |x| x.to_le_bytes())?;
    put_le(w, &b.policy_version, |x| x.to_le_bytes())?;
    put_le(w, &b.weights, |x| x.to_le_bytes())?;
    Ok(())
}

/// Bytes [`encode_batch`] writes for `batch`.
pub fn encoded_batch_len(b: &Batch) -> usize {
    let n = b.len();
    24 + 4 * (b.obs.len() + b.action.len() + b.reward.len() + b.next_obs.len() + b.weights.len())
        + 2 * n
        + 4 * n
        + 16 * n
}

/// Writes `xs` through a small staging buffer, `N` bytes per element.
fn put_le<W: Write, T, const N: usize>(
    w: &mut W,
    xs: &[T],
    to_bytes: impl Fn(&T) -> [u8; N],
) -> io::Result<()> {
    let mut stage = [0u8; 8192];
    let per = stage.len() / N;
    for chunk in xs.chunks(per) {
        for (dst, x) in stage.chunks_exact_mut(N).zip(chunk) {
            dst.copy_from_slice(&to_bytes(x));
        }
        w.write_all(&stage[..chunk.len() * N])?;
    }
    Ok(())
}

/// A bounds-checked little-endian cursor over bytes from disk.
pub(crate) struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    pub(crate) fn new(buf: &'a [u8]) -> Self {
        Self { buf, pos: 0 }
    }
    pub(crate) fn pos(&self) -> usize {
        self.pos
    }
    pub(crate) fn remaining(&self) -> usize {
        self.buf.len() - self.pos
    }
    pub(crate) fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], DecodeError> {
        let have = self.remaining();
        if n > have {
            return Err(DecodeError::Truncated {
                what,
                need: n,
                have,
            });
        }
        let s = &self.buf[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn array<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], DecodeError> {
        let s = self.take(N, what)?;
        let mut out = [0u8; N];
        out.copy_from_slice(s);
        Ok(out)
    }
    pub(crate) fn u32(&mut self, what: &'static str) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.array(what)?))
    }
    pub(crate) fn u64(&mut self, what: &'static str) -> Result<u64, DecodeError> {
        Ok(u64::from_le_bytes(self.array(what)?))
    }
    /// `n` elements of `N` bytes each, converted by `from`.
    fn vec<T, const N: usize>(
        &mut self,
        n: usize,
        what: &'static str,
        from: impl Fn([u8; N]) -> Result<T, DecodeError>,
    ) -> Result<Vec<T>, DecodeError> {
        let bytes = n
            .checked_mul(N)
            .ok_or_else(|| DecodeError::Invalid(format!("{what}: {n} elements overflow")))?;
        let s = self.take(bytes, what)?;
        s.chunks_exact(N)
            .map(|c| {
                let mut a = [0u8; N];
                a.copy_from_slice(c);
                from(a)
            })
            .collect()
    }
}

fn to_usize(x: u64, what: &str) -> Result<usize, DecodeError> {
    usize::try_from(x).map_err(|_| DecodeError::Invalid(format!("{what} {x} does not fit")))
}

/// Reads one batch written by [`encode_batch`] from `r`, checking every length against the
/// bytes that remain before allocating anything.
pub(crate) fn read_batch(r: &mut Reader<'_>) -> Result<Batch, DecodeError> {
    let obs_dim = r.u32("batch obs_dim")? as usize;
    let act_dim = r.u32("batch act_dim")? as usize;
    let n = to_usize(r.u64("batch len")?, "batch len")?;
    let n_weights = to_usize(r.u64("batch weight count")?, "batch weight count")?;
    if n_weights != 0 && n_weights != n {
        return Err(DecodeError::Invalid(format!(
            "batch of {n} transitions carries {n_weights} weights"
        )));
    }
    // Bytes per transition: obs + next_obs + action + reward + weight (f32), two flags,
    // actor_id, episode_id, policy_version.
    let per_row = (2 * obs_dim as u128 + act_dim as u128 + 1) * 4 + 2 + 4 + 8 + 8;
    let need = per_row * n as u128 + 4 * n_weights as u128;
    if need > r.remaining() as u128 {
        return Err(DecodeError::Truncated {
            what: "batch arrays",
            need: usize::try_from(need).unwrap_or(usize::MAX),
            have: r.remaining(),
        });
    }
    let f = |a: [u8; 4]| Ok(f32::from_le_bytes(a));
    let flag = |what: &'static str| {
        move |a: [u8; 1]| match a[0] {
            0 => Ok(false),
            1 => Ok(true),
            v => Err(DecodeError::Invalid(format!(
                "{what} flag holds {v}, not 0 or 1"
            ))),
        }
    };
    let obs = r.vec(n * obs_dim, "batch obs", f)?;
    let action = r.vec(n * act_dim, "batch action", f)?;
    let reward = r.vec(n, "batch reward", f)?;
    let next_obs = r.vec(n * obs_dim, "batch next_obs", f)?;
    let terminated = r.vec(n, "batch terminated", flag("terminated"))?;
    let truncated = r.vec(n, "batch truncated", flag("truncated"))?;
    let actor_id = r.vec(n, "batch actor_id", |a| Ok(u32::from_le_bytes(a)))?;
    let episode_id = r.vec(n, "batch episode_id", |a| Ok(u64::from_le_bytes(a)))?;
    let policy_version = r.vec(n, "batch policy_version", |a| Ok(u64::from_le_bytes(a)))?;
    let weights = r.vec(n_weights, "batch weights", f)?;
    Ok(Batch {
        obs_dim,
        act_dim,
        obs,
        action,
        reward,
        next_obs,
        terminated,
        truncated,
        actor_id,
        episode_id,
        policy_version,
        weights,
    })
}

/// Decodes a batch that fills `bytes` exactly.
pub fn decode_batch(bytes: &[u8]) -> Result<Batch, DecodeError> {
    let mut r = Reader::new(bytes);
    let b = read_batch(&mut r)?;
    if r.remaining() != 0 {
        return Err(DecodeError::Invalid(format!(
            "{} bytes left over after the batch",
            r.remaining()
        )));
    }
    Ok(b)
}

/// Decodes a record payload: table name, sample count, batch, filling `bytes` exactly.
pub fn decode_payload(bytes: &[u8]) -> Result<(String, u64, Batch), DecodeError> {
    let mut r = Reader::new(bytes);
    let len = r.u32("table name length")? as usize;
    if len == 0 || len > MAX_TABLE_NAME_BYTES {
        return Err(DecodeError::Invalid(format!(
            "table name length {len} outside 1..={MAX_TABLE_NAME_BYTES}"
        )));
    }
    let name = std::str::from_utf8(r.take(len, "table name")?)
        .map_err(|e| DecodeError::Invalid(format!("table name is not UTF-8: {e}")))?
        .to_owned();
    let sampled = r.u64("sample count")?;
    let batch = read_batch(&mut r)?;
    if r.remaining() != 0 {
        return Err(DecodeError::Invalid(format!(
            "{} bytes left over after the batch",
            r.remaining()
        )));
    }
    Ok((name, sampled, batch))
}

// ---------------------------------------------------------------------------------------------
// Records and segments on disk

/// A record read back from the log.
#[derive(Clone, Debug, PartialEq)]
pub struct WalRecord {
    pub seq: u64,
    pub table: String,
    /// Transitions inserted (empty for a sample-count record).
    pub batch: Batch,
    /// Transitions sampled from the table (0 for an insert).
    pub sampled: u64,
}

impl WalRecord {
    /// Replays the record into `table`: inserts the batch (if any) and adds the sample count.
    pub fn apply(&self, table: &mut Table) -> Result<(), TableError> {
        if !self.batch.is_empty() {
            table.insert(&self.batch)?;
        }
        if self.sampled > 0 {
            let (inserted, sampled) = (table.inserted(), table.sampled());
            table.set_counters(inserted, sampled.saturating_add(self.sampled));
        }
        Ok(())
    }
}

/// Why the log ended where it did.
#[derive(Clone, Debug, PartialEq)]
pub enum TailReason {
    /// The file ends in the middle of a record (a write cut short by a crash).
    Torn { need: usize, have: usize },
    /// Only zero bytes follow (space the file system allocated but never filled).
    ZeroFilled,
    /// A record does not start with the record magic.
    BadMagic { found: u32 },
    /// A record's length field is beyond [`MAX_RECORD_BYTES`].
    BadLength { len: u64 },
    /// A record's checksum does not match its bytes.
    Checksum { stored: u32, computed: u32 },
    /// A record's seq is not the one that must come next.
    BadSeq { expected: u64, found: u64 },
    /// The checksum matched but the payload does not decode.
    BadPayload(String),
    /// The segment header is missing, short or wrong.
    BadHeader(String),
}

impl TailReason {
    /// Whether this looks like an interrupted write rather than damaged data.
    pub fn is_torn(&self) -> bool {
        matches!(self, TailReason::Torn { .. } | TailReason::ZeroFilled)
    }
}

impl fmt::Display for TailReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TailReason::Torn { need, have } => {
                write!(f, "torn record: needs {need} bytes, {have} remain")
            }
            TailReason::ZeroFilled => write!(f, "zero-filled tail"),
            TailReason::BadMagic { found } => write!(f, "bad record magic {found:#010x}"),
            TailReason::BadLength { len } => {
                write!(
                    f,
                    "record length {len} over the {MAX_RECORD_BYTES}-byte limit"
                )
            }
            TailReason::Checksum { stored, computed } => write!(
                f,
                "checksum mismatch: stored {stored:#010x}, computed {computed:#010x}"
            ),
            TailReason::BadSeq { expected, found } => {
                write!(f, "sequence {found} where {expected} must come")
            }
            TailReason::BadPayload(e) => write!(f, "undecodable payload: {e}"),
            TailReason::BadHeader(e) => write!(f, "bad segment header: {e}"),
        }
    }
}

/// Where the log was found damaged on open, and what was done about it.
#[derive(Clone, Debug, PartialEq)]
pub struct TailReport {
    /// The segment holding the first bad byte.
    pub segment: PathBuf,
    /// Byte offset of the first bad byte in that segment (0: its header was bad).
    pub offset: u64,
    pub reason: TailReason,
    /// Bytes cut from that segment (all of it when the header was bad).
    pub bytes_dropped: u64,
    /// Where the dropped bytes were saved, for damage that is not a torn write.
    pub saved_to: Option<PathBuf>,
    /// Later segments renamed aside (they follow damaged data, so they are not replayed).
    pub quarantined: Vec<PathBuf>,
}

impl fmt::Display for TailReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} at byte {}: {}; dropped {} bytes",
            self.segment.display(),
            self.offset,
            self.reason,
            self.bytes_dropped
        )?;
        if !self.quarantined.is_empty() {
            write!(f, ", set aside {} later segment(s)", self.quarantined.len())?;
        }
        Ok(())
    }
}

/// What [`Wal::open`] found.
#[derive(Debug, Default)]
pub struct Recovery {
    /// Valid records with `seq > recover_after`, in seq order.
    pub records: Vec<WalRecord>,
    /// Valid records at or below `recover_after` (checked, not decoded).
    pub skipped: u64,
    /// Segments scanned.
    pub segments: usize,
    /// The seq the next append gets.
    pub next_seq: u64,
    /// The damage found and cut off, if any.
    pub tail: Option<TailReport>,
    /// Ranges `[from, to)` of seqs above `recover_after` that the log does not hold although
    /// later ones are there (e.g. segments deleted past the snapshot being restored).
    pub gaps: Vec<(u64, u64)>,
}

/// Counters since open.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WalStats {
    pub appends: u64,
    pub transitions: u64,
    /// Leader write rounds; with `sync` each is one `fdatasync`.
    pub syncs: u64,
    pub bytes_written: u64,
    pub segments_created: u64,
}

fn segment_name(first_seq: u64) -> String {
    format!("wal-{first_seq:020}.log")
}

fn parse_segment_name(name: &str) -> Option<u64> {
    let digits = name.strip_prefix("wal-")?.strip_suffix(".log")?;
    if digits.len() != 20 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

fn segment_header(first_seq: u64) -> [u8; SEGMENT_HEADER_BYTES] {
    let mut h = [0u8; SEGMENT_HEADER_BYTES];
    h[..8].copy_from_slice(SEGMENT_MAGIC);
    h[8..16].copy_from_slice(&first_seq.to_le_bytes());
    let crc = crc32fast::hash(&h[..16]);
    h[16..].copy_from_slice(&crc.to_le_bytes());
    h
}

fn check_segment_header(bytes: &[u8], name_seq: u64) -> Result<u64, TailReason> {
    if bytes.len() < SEGMENT_HEADER_BYTES {
        return Err(TailReason::BadHeader(format!(
            "{} bytes, a header needs {SEGMENT_HEADER_BYTES}",
            bytes.len()
        )));
    }
    if &bytes[..8] != SEGMENT_MAGIC {
        return Err(TailReason::BadHeader("wrong magic".into()));
    }
    let stored = u32::from_le_bytes([bytes[16], bytes[17], bytes[18], bytes[19]]);
    let computed = crc32fast::hash(&bytes[..16]);
    if stored != computed {
        return Err(TailReason::BadHeader(format!(
            "checksum {stored:#010x}, computed {computed:#010x}"
        )));
    }
    let mut s = [0u8; 8];
    s.copy_from_slice(&bytes[8..16]);
    let first = u64::from_le_bytes(s);
    if first != name_seq {
        return Err(TailReason::BadHeader(format!(
            "header says first seq {first}, file name says {name_seq}"
        )));
    }
    Ok(first)
}

/// Checks the record at the start of `buf`; returns its seq, payload and framed length.
fn check_record(buf: &[u8], expected_seq: u64) -> Result<(u64, &[u8], usize), TailReason> {
    if buf.iter().all(|&b| b == 0) {
        return Err(TailReason::ZeroFilled);
    }
    if buf.len() < RECORD_HEADER_BYTES {
        return Err(TailReason::Torn {
            need: RECORD_HEADER_BYTES,
            have: buf.len(),
        });
    }
    let word = |i: usize| u32::from_le_bytes([buf[i], buf[i + 1], buf[i + 2], buf[i + 3]]);
    let magic = word(0);
    if magic != RECORD_MAGIC {
        return Err(TailReason::BadMagic { found: magic });
    }
    let len = word(4) as usize;
    if len > MAX_RECORD_BYTES {
        return Err(TailReason::BadLength { len: len as u64 });
    }
    let total = RECORD_HEADER_BYTES + len;
    if buf.len() < total {
        return Err(TailReason::Torn {
            need: total,
            have: buf.len(),
        });
    }
    let stored = word(8);
    let mut h = crc32fast::Hasher::new();
    h.update(&buf[..8]);
    h.update(&buf[12..total]);
    let computed = h.finalize();
    if stored != computed {
        return Err(TailReason::Checksum { stored, computed });
    }
    let mut s = [0u8; 8];
    s.copy_from_slice(&buf[12..20]);
    let seq = u64::from_le_bytes(s);
    if seq != expected_seq {
        return Err(TailReason::BadSeq {
            expected: expected_seq,
            found: seq,
        });
    }
    Ok((seq, &buf[RECORD_HEADER_BYTES..total], total))
}

fn sync_dir(dir: &Path) -> Result<(), WalError> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io_err(dir))
}

/// A path next to `path` with `suffix` appended that does not exist yet.
fn aside_path(path: &Path, suffix: &str) -> PathBuf {
    let base = path.as_os_str().to_string_lossy().into_owned();
    let mut candidate = PathBuf::from(format!("{base}.{suffix}"));
    let mut k = 1;
    while candidate.exists() {
        candidate = PathBuf::from(format!("{base}.{suffix}.{k}"));
        k += 1;
    }
    candidate
}

/// The segment files in `dir`, by first seq.
fn list_segments(dir: &Path) -> Result<Vec<(u64, PathBuf)>, WalError> {
    let mut out = Vec::new();
    for entry in fs::read_dir(dir).map_err(io_err(dir))? {
        let entry = entry.map_err(io_err(dir))?;
        if let Some(seq) = entry.file_name().to_str().and_then(parse_segment_name) {
            out.push((seq, entry.path()));
        }
    }
    out.sort();
    Ok(out)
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
    size: u64,
    records: u64,
}

impl Active {
    fn create(dir: &Path, first_seq: u64, sync: bool) -> Result<Self, WalError> {
        let path = dir.join(segment_name(first_seq));
        let mut file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(io_err(&path))?;
        file.write_all(&segment_header(first_seq))
            .map_err(io_err(&path))?;
        if sync {
            file.sync_all().map_err(io_err(&path))?;
            sync_dir(dir)?;
        }
        Ok(Self {
            file,
            path,
            first_seq,
            size: SEGMENT_HEADER_BYTES as u64,
            records: 0,
        })
    }

    fn reopen(path: PathBuf, first_seq: u64, size: u64, records: u64) -> Result<Self, WalError> {
        let file = OpenOptions::new()
            .append(true)
            .open(&path)
            .map_err(io_err(&path))?;
        Ok(Self {
            file,
            path,
            first_seq,
            size,
            records,
        })
    }

    fn write(&mut self, bytes: &[u8]) -> Result<(), WalError> {
        self.file.write_all(bytes).map_err(io_err(&self.path))?;
        self.size += bytes.len() as u64;
        Ok(())
    }
}

struct Io {
    active: Active,
    wbuf: Vec<u8>,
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
}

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
        mut on_record: impl FnMut(WalRecord),
    ) -> Result<(Wal, Recovery), WalError> {
        let dir = dir.as_ref().to_path_buf();
        fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        let after = opts.recover_after.unwrap_or(0);
        let segments = list_segments(&dir)?;
        let mut recovery = Recovery {
            segments: segments.len(),
            ..Recovery::default()
        };

        // Scan. `valid` collects (path, first_seq, end_seq, size, records) of good segments.
        let mut valid: Vec<(PathBuf, u64, u64, u64, u64)> = Vec::new();
        let mut damage: Option<(usize, u64, TailReason, u64)> = None;
        let mut expected: Option<u64> = None;
        let mut want = after + 1;
        let mut gaps = Vec::new();
        'segments: for (i, (name_seq, path)) in segments.iter().enumerate() {
            let bytes = fs::read(path).map_err(io_err(path))?;
            let first = match check_segment_header(&bytes, *name_seq) {
                Ok(first) => first,
                Err(reason) => {
                    damage = Some((i, 0, reason, bytes.len() as u64));
                    break;
                }
            };
            if let Some(e) = expected {
                if first < e {
                    let reason = TailReason::BadHeader(format!(
                        "first seq {first} overlaps the previous segment, which ends before {e}"
                    ));
                    damage = Some((i, 0, reason, bytes.len() as u64));
                    break;
                }
            }
            let mut pos = SEGMENT_HEADER_BYTES;
            let mut next = first;
            let mut count = 0;
            while pos < bytes.len() {
                let checked = check_record(&bytes[pos..], next).and_then(|(seq, payload, n)| {
                    if seq > after {
                        let (table, sampled, batch) = decode_payload(payload)
                            .map_err(|e| TailReason::BadPayload(e.to_string()))?;
                        let record = WalRecord {
                            seq,
                            table,
                            batch,
                            sampled,
                        };
                        Ok((Some(record), n))
                    } else {
                        Ok((None, n))
                    }
                });
                match checked {
                    Ok((record, n)) => {
                        match record {
                            Some(r) => {
                                if r.seq > want {
                                    gaps.push((want, r.seq));
                                }
                                want = r.seq + 1;
                                on_record(r);
                            }
                            None => recovery.skipped += 1,
                        }
                        pos += n;
                        next += 1;
                        count += 1;
                    }
                    Err(reason) => {
                        valid.push((path.clone(), first, next, pos as u64, count));
                        damage = Some((i, pos as u64, reason, (bytes.len() - pos) as u64));
                        break 'segments;
                    }
                }
            }
            valid.push((path.clone(), first, next, pos as u64, count));
            expected = Some(next);
        }

        if !gaps.is_empty() {
            tracing::warn!(wal = %dir.display(), ?gaps, "write-ahead log misses seqs");
        }
        recovery.gaps = gaps;

        // Cut the damage off.
        if let Some((i, offset, reason, dropped)) = damage {
            let path = segments[i].1.clone();
            let mut saved_to = None;
            if offset == 0 {
                // Nothing of this segment is usable: set the whole file aside.
                let aside = aside_path(&path, "corrupt");
                fs::rename(&path, &aside).map_err(io_err(&path))?;
                saved_to = Some(aside);
            } else {
                if !reason.is_torn() {
                    let bytes = fs::read(&path).map_err(io_err(&path))?;
                    let aside = aside_path(&path, "corrupt-tail");
                    let start = usize::try_from(offset)
                        .unwrap_or(bytes.len())
                        .min(bytes.len());
                    fs::write(&aside, &bytes[start..]).map_err(io_err(&aside))?;
                    saved_to = Some(aside);
                }
                let f = OpenOptions::new()
                    .write(true)
                    .open(&path)
                    .map_err(io_err(&path))?;
                f.set_len(offset).map_err(io_err(&path))?;
                f.sync_all().map_err(io_err(&path))?;
            }
            let mut quarantined = Vec::new();
            for (_, later) in &segments[i + 1..] {
                let aside = aside_path(later, "corrupt");
                fs::rename(later, &aside).map_err(io_err(later))?;
                quarantined.push(aside);
            }
            sync_dir(&dir)?;
            let report = TailReport {
                segment: path,
                offset,
                reason,
                bytes_dropped: dropped,
                saved_to,
                quarantined,
            };
            tracing::warn!(wal = %dir.display(), "write-ahead log damaged, cut off: {report}");
            recovery.tail = Some(report);
        }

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
            }),
            closed: Mutex::new(closed),
            appends: AtomicU64::new(0),
            transitions: AtomicU64::new(0),
            syncs: AtomicU64::new(0),
            bytes_written: AtomicU64::new(0),
            segments_created: AtomicU64::new(created),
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
        self.prepare_record(table, 0, batch)
    }

    /// Encodes a sample-count record; takes no lock.
    pub fn prepare_sampled(&self, table: &str, n: u64) -> Result<PreparedRecord, WalError> {
        self.prepare_record(table, n, &Batch::default())
    }

    fn prepare_record(
        &self,
        table: &str,
        sampled: u64,
        batch: &Batch,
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
        batch.validate().map_err(invalid)?;
        if !batch.weights.is_empty() && batch.weights.len() != batch.len() {
            return Err(invalid(format!(
                "{} weights for {} transitions",
                batch.weights.len(),
                batch.len()
            )));
        }
        let payload_len = 4 + table.len() + 8 + encoded_batch_len(batch);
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
        if group.is_empty() {
            return Ok(());
        }
        let mut io = lock(&self.io);
        let Io { active, wbuf } = &mut *io;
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
                let next = Active::create(&self.dir, *seq, self.opts.sync)?;
                self.segments_created.fetch_add(1, Ordering::Relaxed);
                let old = std::mem::replace(active, next);
                lock(&self.closed).push(ClosedSegment {
                    path: old.path,
                    end_seq: *seq,
                });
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
        if wbuf.capacity() > 4 << 20 {
            *wbuf = Vec::new();
        }
        self.syncs.fetch_add(1, Ordering::Relaxed);
        self.bytes_written.fetch_add(written, Ordering::Relaxed);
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
    use maxent_core::batch::{BatchSpec, Transition};
    use maxent_core::rng::Rng;

    fn batch(seed: u64, n: usize, obs_dim: usize, act_dim: usize) -> Batch {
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

    fn tmpdir(tag: &str) -> PathBuf {
        static N: AtomicU64 = AtomicU64::new(0);
        let d = std::env::temp_dir().join(format!(
            "maxent-wal-unit-{tag}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn batch_codec_round_trips_including_weights() {
        let mut b = batch(1, 37, 3, 2);
        let mut bytes = Vec::new();
        encode_batch(&mut bytes, &b).unwrap();
        assert_eq!(bytes.len(), encoded_batch_len(&b));
        assert_eq!(decode_batch(&bytes).unwrap(), b);
        b.weights = (0..37).map(|i| i as f32 * 0.5).collect();
        bytes.clear();
        encode_batch(&mut bytes, &b).unwrap();
        assert_eq!(bytes.len(), encoded_batch_len(&b));
        assert_eq!(decode_batch(&bytes).unwrap(), b);
        // An empty batch too.
        let e = Batch::with_capacity(
            BatchSpec {
                obs_dim: 3,
                act_dim: 1,
            },
            0,
        );
        bytes.clear();
        encode_batch(&mut bytes, &e).unwrap();
        assert_eq!(decode_batch(&bytes).unwrap(), e);
    }

    #[test]
    fn encode_rejects_inconsistent_arrays() {
        let mut b = batch(2, 4, 3, 1);
        b.obs.pop();
        assert!(encode_batch(&mut Vec::new(), &b).is_err());
    }

    #[test]
    fn decoding_every_prefix_and_random_mutations_never_panics() {
        let b = batch(3, 9, 3, 1);
        let mut payload = Vec::new();
        payload.extend_from_slice(&3u32.to_le_bytes());
        payload.extend_from_slice(b"abc");
        payload.extend_from_slice(&5u64.to_le_bytes());
        encode_batch(&mut payload, &b).unwrap();
        assert_eq!(decode_payload(&payload).unwrap(), ("abc".to_string(), 5, b));
        for cut in 0..payload.len() {
            assert!(decode_payload(&payload[..cut]).is_err(), "prefix {cut}");
        }
        let mut rng = Rng::seed(9);
        for _ in 0..2000 {
            let mut p = payload.clone();
            for _ in 0..1 + rng.below(4) {
                let i = rng.below(p.len());
                p[i] = rng.next_u64() as u8;
            }
            let _ = decode_payload(&p);
        }
        // Huge claimed lengths must fail before allocating.
        let mut huge = Vec::new();
        huge.extend_from_slice(&1u32.to_le_bytes());
        huge.extend_from_slice(b"t");
        huge.extend_from_slice(&0u64.to_le_bytes());
        huge.extend_from_slice(&u32::MAX.to_le_bytes());
        huge.extend_from_slice(&u32::MAX.to_le_bytes());
        huge.extend_from_slice(&u64::MAX.to_le_bytes());
        huge.extend_from_slice(&0u64.to_le_bytes());
        assert!(matches!(
            decode_payload(&huge),
            Err(DecodeError::Truncated { .. })
        ));
    }

    #[test]
    fn bad_flag_byte_is_rejected() {
        let b = batch(4, 2, 1, 1);
        let mut bytes = Vec::new();
        encode_batch(&mut bytes, &b).unwrap();
        let flag_at = 24 + 4 * (2 + 2 + 2 + 2);
        bytes[flag_at] = 7;
        assert!(decode_batch(&bytes)
            .unwrap_err()
            .to_string()
            .contains("flag"));
    }

    #[test]
    fn segment_names_parse_strictly() {
        assert_eq!(parse_segment_name(&segment_name(42)), Some(42));
        assert_eq!(parse_segment_name("wal-42.log"), None);
        assert_eq!(parse_segment_name("wal-0000000000000000004x.log"), None);
        assert_eq!(
            parse_segment_name("wal-00000000000000000042.log.corrupt"),
            None
        );
    }

    #[test]
    fn rejects_invalid_batches_and_names_without_logging() {
        let dir = tmpdir("invalid");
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
        let dir = tmpdir("drop");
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
