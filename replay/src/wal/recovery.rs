//! Recovery: reading every segment back when the log is opened, handing on the valid records,
//! and cutting the log off at the first bad byte (a torn write or damage), with a report of
//! what was cut and where it was saved.

use std::fmt;
use std::fs::{self, OpenOptions};
use std::path::{Path, PathBuf};

use maxent_core::batch::Batch;

use super::format::{
    check_record, check_segment_header, decode_payload, parse_segment_name, SEGMENT_HEADER_BYTES,
};
use super::{io_err, sync_dir, WalError, MAX_RECORD_BYTES};
use crate::producers::ProducerTag;
use crate::table::{Table, TableError};

/// A record read back from the log.
#[derive(Clone, Debug, PartialEq)]
pub struct WalRecord {
    pub seq: u64,
    pub table: String,
    /// Transitions inserted (empty for a sample-count record).
    pub batch: Batch,
    /// Transitions sampled from the table (0 for an insert).
    pub sampled: u64,
    /// The inserting producer's tag, for exactly-once inserts (see [`crate::producers`]).
    pub producer: Option<ProducerTag>,
}

impl WalRecord {
    /// Replays the record into `table`: inserts the batch (if any), moves its producer's entry
    /// on and adds the sample count.
    pub fn apply(&self, table: &mut Table) -> Result<(), TableError> {
        if !self.batch.is_empty() {
            table.insert(&self.batch)?;
        }
        if let Some(tag) = &self.producer {
            table.producers_mut().record(tag, self.seq);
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
    /// Only zero bytes follow. Recovery takes this as the clean end of a segment (the unused
    /// end of a zero-filled one, see the module docs of `wal`), so no report carries it.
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

/// What [`Wal::open`](super::Wal::open) found.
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

/// A segment recovery kept: (path, first seq, end seq, size, records), its end seq being one
/// past its last valid record and its size the bytes up to the end of that record.
pub(super) type ValidSegment = (PathBuf, u64, u64, u64, u64);

/// Scans every segment in `dir` and hands each valid record with `seq > after` to
/// `on_record`; cuts the log off at the first bad byte (see the module docs). Returns the
/// segments that remain valid, oldest first, and what was found (`records` empty, `next_seq`
/// not yet set: the writer fills that in).
pub(super) fn recover(
    dir: &Path,
    after: u64,
    mut on_record: impl FnMut(WalRecord),
) -> Result<(Vec<ValidSegment>, Recovery), WalError> {
    let segments = list_segments(dir)?;
    let mut recovery = Recovery {
        segments: segments.len(),
        ..Recovery::default()
    };

    // Scan. `valid` collects (path, first_seq, end_seq, size, records) of good segments.
    let mut valid: Vec<ValidSegment> = Vec::new();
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
                    let (table, sampled, batch, producer) = decode_payload(payload)
                        .map_err(|e| TailReason::BadPayload(e.to_string()))?;
                    let record = WalRecord {
                        seq,
                        table,
                        batch,
                        sampled,
                        producer,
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
                // The unused end of a zero-filled segment (see `super::prealloc`): nothing was
                // ever written there, so the segment simply ends. Later segments still follow:
                // their headers' first seqs show any gap.
                Err(TailReason::ZeroFilled) => break,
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
                // Without the zeros at the very end: a zero-filled segment's unused space
                // would make the copy as large as the segment.
                let end = bytes
                    .iter()
                    .rposition(|&b| b != 0)
                    .map_or(start, |i| i + 1)
                    .max(start);
                fs::write(&aside, &bytes[start..end]).map_err(io_err(&aside))?;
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
        sync_dir(dir)?;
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

    Ok((valid, recovery))
}
