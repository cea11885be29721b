//! Durability of the replay service: the write-ahead log and snapshots, end to end.
//!
//! Round trips across segment rolls, torn and corrupted tails (cut, reported, and appended
//! after), garbage on disk, group commit under 16 threads, a real SIGKILL of a child process,
//! and snapshot + WAL restores (including a damaged newest snapshot) that must reproduce tables
//! and counters exactly. The `bench_*` tests are `#[ignore]`d measurements:
//! `cargo test --release -p maxent-replay --test durability -- --ignored --nocapture`.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::fs;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use maxent_core::batch::{Batch, BatchSpec, Transition};
use maxent_core::rng::Rng;
use maxent_replay::snapshot::{
    load_latest, load_latest_report, wal_truncation_point, write_snapshot, Snapshotter,
    TableSnapshot,
};
use maxent_replay::wal::{encode_batch, TailReason, Wal, WalOptions, WalRecord};
use maxent_replay::Table;

mod common;
use common::TempDir;

// ---------------------------------------------------------------------------------------------
// Helpers

const PENDULUM: BatchSpec = BatchSpec {
    obs_dim: 3,
    act_dim: 1,
};

/// `n` Pendulum-shaped transitions, all fields drawn from `seed`; `actor` and `tag` are stamped
/// on `actor_id` and `episode_id` so a record can be traced back to who wrote it.
fn pendulum(seed: u64, n: usize, actor: u32, tag: u64) -> Batch {
    let mut rng = Rng::seed(seed);
    let mut b = Batch::with_capacity(PENDULUM, n);
    for i in 0..n {
        b.push(&Transition {
            obs: rng.normal_vec_f32(3),
            action: vec![rng.uniform_in(-2.0, 2.0) as f32],
            reward: -(rng.uniform() as f32) * 16.0,
            next_obs: rng.normal_vec_f32(3),
            terminated: false,
            truncated: i % 200 == 199,
            actor_id: actor,
            episode_id: tag,
            policy_version: rng.below(1000) as u64,
        });
    }
    b
}

fn crc_of(b: &Batch) -> u32 {
    let mut bytes = Vec::new();
    encode_batch(&mut bytes, b).unwrap();
    crc32fast::hash(&bytes)
}

fn opts(sync: bool) -> WalOptions {
    WalOptions {
        sync,
        ..WalOptions::default()
    }
}

fn segment_files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let n = p.file_name().unwrap().to_string_lossy();
            n.starts_with("wal-") && n.ends_with(".log")
        })
        .collect();
    v.sort();
    v
}

/// (table, content checksum, len, inserted, sampled) — what a restore must reproduce.
type TableState = (String, u32, usize, u64, u64);

fn state_of(t: &Table) -> TableState {
    (
        t.name().to_string(),
        crc_of(&t.contents()),
        t.len(),
        t.inserted(),
        t.sampled(),
    )
}

// ---------------------------------------------------------------------------------------------
// The WAL by itself

#[test]
fn round_trip_across_segment_rolls_and_truncation() {
    let d = TempDir::new("roll");
    let o = WalOptions {
        segment_bytes: 64 << 10,
        sync: false,
        recover_after: None,
    };
    let (wal, rec) = Wal::open(d.path(), o.clone()).unwrap();
    assert!(rec.records.is_empty() && rec.tail.is_none());
    assert_eq!(rec.next_seq, 1);
    let mut expect: Vec<WalRecord> = Vec::new();
    for i in 0..300u64 {
        let table = ["alpha", "beta", "gamma"][i as usize % 3].to_string();
        let (batch, sampled, seq) = if i % 10 == 9 {
            (Batch::default(), i, wal.log_sampled(&table, i).unwrap())
        } else {
            let b = pendulum(i, 1 + (i as usize * 37) % 300, i as u32, i);
            let seq = wal.append(&table, &b).unwrap();
            (b, 0, seq)
        };
        assert_eq!(seq, i + 1);
        expect.push(WalRecord {
            seq,
            table,
            batch,
            sampled,
            producer: None,
        });
    }
    wal.sync().unwrap();
    let n_segments = wal.segments().len();
    assert!(n_segments >= 10, "only {n_segments} segments");
    assert_eq!(segment_files(d.path()).len(), n_segments);
    drop(wal);

    let (wal, rec) = Wal::open(d.path(), o.clone()).unwrap();
    assert!(rec.tail.is_none() && rec.gaps.is_empty());
    assert_eq!(rec.records, expect);
    assert_eq!(rec.next_seq, 301);
    assert_eq!(wal.append("alpha", &pendulum(1, 5, 0, 0)).unwrap(), 301);

    // Delete what a snapshot covering seqs < 150 makes redundant.
    let removed = wal.truncate_before(150).unwrap();
    assert!(removed >= 3, "removed {removed}");
    drop(wal);
    let (_, rec) = Wal::open(d.path(), o.clone()).unwrap();
    let first = rec.records[0].seq;
    assert!(first > 1 && first <= 150, "first kept seq {first}");
    assert_eq!(rec.records.len() as u64, 301 - first + 1);
    assert_eq!(
        &rec.records[..300 - first as usize + 1],
        &expect[first as usize - 1..]
    );

    // Only what the snapshot does not cover comes back.
    let (_, rec) = Wal::open(
        d.path(),
        WalOptions {
            recover_after: Some(200),
            ..o
        },
    )
    .unwrap();
    assert_eq!(rec.records.first().unwrap().seq, 201);
    assert_eq!(rec.records.len(), 101);
    assert_eq!(rec.skipped, 200 - first + 1);
}

/// Writes `n` records of 20 transitions; returns them, the segment file, and where the last
/// record starts and ends.
fn small_log(dir: &Path, n: u64) -> (Vec<Batch>, PathBuf, usize, usize) {
    let (wal, _) = Wal::open(dir, opts(false)).unwrap();
    let mut batches = Vec::new();
    let seg = segment_files(dir)[0].clone();
    let mut start = 0;
    for i in 0..n {
        start = fs::metadata(&seg).unwrap().len() as usize;
        let b = pendulum(100 + i, 20, 1, i);
        wal.append("t", &b).unwrap();
        batches.push(b);
    }
    let end = fs::metadata(&seg).unwrap().len() as usize;
    (batches, seg, start, end)
}

/// Opens a damaged copy, checks what was cut, appends, reopens: the log must go on cleanly.
fn check_recovers(dir: &Path, good: &[Batch], cut_at: usize, torn: Option<bool>) {
    let (wal, rec) = Wal::open(dir, opts(false)).unwrap();
    let tail = rec.tail.as_ref().expect("damage must be reported");
    assert_eq!(tail.offset as usize, cut_at, "{tail}");
    if let Some(torn) = torn {
        assert_eq!(tail.reason.is_torn(), torn, "{tail}");
    }
    if !tail.reason.is_torn() && tail.offset > 0 {
        assert!(tail.saved_to.as_ref().unwrap().exists());
    }
    let got: Vec<&Batch> = rec.records.iter().map(|r| &r.batch).collect();
    assert_eq!(got, good.iter().collect::<Vec<_>>());
    let fresh = pendulum(999, 7, 9, 9);
    assert_eq!(wal.append("t", &fresh).unwrap(), good.len() as u64 + 1);
    drop(wal);
    let (_, rec) = Wal::open(dir, opts(false)).unwrap();
    assert!(rec.tail.is_none(), "{:?}", rec.tail);
    assert_eq!(rec.records.len(), good.len() + 1);
    assert_eq!(rec.records.last().unwrap().batch, fresh);
}

#[test]
fn torn_tail_at_many_offsets_is_cut_reported_and_appended_after() {
    let src = TempDir::new("torn-src");
    let (batches, seg, start, end) = small_log(src.path(), 5);
    let bytes = fs::read(&seg).unwrap();
    let name = seg.file_name().unwrap().to_str().unwrap().to_string();
    let mid = (start + end) / 2;
    for cut in [
        start + 1,
        start + 3,
        start + 8,
        start + 19,
        start + 20,
        start + 21,
        mid,
        end - 1,
    ] {
        let d = TempDir::new("torn");
        fs::write(d.join(&name), &bytes[..cut]).unwrap();
        check_recovers(d.path(), &batches[..4], start, Some(true));
    }
    // Cut exactly between records: nothing to report.
    let d = TempDir::new("torn-clean");
    fs::write(d.join(&name), &bytes[..start]).unwrap();
    let (_, rec) = Wal::open(d.path(), opts(false)).unwrap();
    assert!(rec.tail.is_none());
    assert_eq!(rec.records.len(), 4);
    // Cut inside the segment header: the segment is set aside, the log restarts.
    let d = TempDir::new("torn-header");
    fs::write(d.join(&name), &bytes[..10]).unwrap();
    check_recovers(d.path(), &[], 0, None);
    // Zero-filled space after the last record (a zero-filled segment's unused end, or what
    // some file systems leave after a crash): the segment simply ends there, and the next
    // append overwrites the zeros.
    let d = TempDir::new("torn-zeros");
    let mut z = bytes[..start].to_vec();
    z.extend(std::iter::repeat_n(0u8, 4096));
    fs::write(d.join(&name), &z).unwrap();
    let (wal, rec) = Wal::open(d.path(), opts(false)).unwrap();
    assert!(rec.tail.is_none(), "{:?}", rec.tail);
    assert_eq!(rec.records.len(), 4);
    wal.append("t", &batches[4]).unwrap();
    drop(wal);
    assert_eq!(fs::read(d.join(&name)).unwrap()[..end], bytes[..end]);
    let (_, rec) = Wal::open(d.path(), opts(false)).unwrap();
    assert!(rec.tail.is_none(), "{:?}", rec.tail);
    let got: Vec<&Batch> = rec.records.iter().map(|r| &r.batch).collect();
    assert_eq!(got, batches.iter().collect::<Vec<_>>());
}

#[test]
fn flipped_bytes_in_the_last_record_are_detected() {
    let src = TempDir::new("flip-src");
    let (batches, seg, start, end) = small_log(src.path(), 5);
    let bytes = fs::read(&seg).unwrap();
    let name = seg.file_name().unwrap().to_str().unwrap().to_string();
    // magic, length, crc, seq, table name, payload middle, last byte
    for at in [
        start + 1,
        start + 5,
        start + 9,
        start + 13,
        start + 24,
        (start + end) / 2,
        end - 1,
    ] {
        let d = TempDir::new("flip");
        let mut b = bytes.clone();
        b[at] ^= 0x04;
        fs::write(d.join(&name), &b).unwrap();
        // A damaged length may read as a torn record; anything else is damage, not a tear.
        let torn = if (start + 4..start + 8).contains(&at) {
            None
        } else {
            Some(false)
        };
        check_recovers(d.path(), &batches[..4], start, torn);
    }
    let d = TempDir::new("flip-reason");
    let mut b = bytes.clone();
    b[end - 1] ^= 1;
    fs::write(d.join(&name), &b).unwrap();
    let (_, rec) = Wal::open(d.path(), opts(false)).unwrap();
    assert!(matches!(
        rec.tail.unwrap().reason,
        TailReason::Checksum { .. }
    ));
}

#[test]
fn damage_inside_the_log_sets_later_segments_aside() {
    let d = TempDir::new("mid");
    let o = WalOptions {
        segment_bytes: 8 << 10,
        sync: false,
        recover_after: None,
    };
    let (wal, _) = Wal::open(d.path(), o.clone()).unwrap();
    let batches: Vec<Batch> = (0..40).map(|i| pendulum(i, 40, 0, i)).collect();
    for b in &batches {
        wal.append("t", b).unwrap();
    }
    drop(wal);
    let segs = segment_files(d.path());
    assert!(segs.len() >= 5);
    // Damage the first record of the third segment.
    let mut b = fs::read(&segs[2]).unwrap();
    b[30] ^= 0xff;
    fs::write(&segs[2], &b).unwrap();
    let first_bad: u64 = segs[2].file_name().unwrap().to_str().unwrap()[4..24]
        .parse()
        .unwrap();
    let (wal, rec) = Wal::open(d.path(), o.clone()).unwrap();
    let tail = rec.tail.unwrap();
    assert_eq!(tail.segment, segs[2]);
    assert_eq!(tail.offset, 20);
    assert_eq!(tail.quarantined.len(), segs.len() - 3);
    assert!(tail.quarantined.iter().all(|p| p.exists()));
    assert_eq!(rec.records.len() as u64, first_bad - 1);
    assert_eq!(rec.next_seq, first_bad);
    assert_eq!(wal.append("t", &batches[0]).unwrap(), first_bad);
    drop(wal);
    let (_, rec) = Wal::open(d.path(), o).unwrap();
    assert!(rec.tail.is_none());
    assert_eq!(rec.records.len() as u64, first_bad);
}

/// Files in `dir` whose names the log gives its zero-filled segments-to-be.
fn prealloc_files(dir: &Path) -> Vec<PathBuf> {
    fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let n = p.file_name().unwrap().to_string_lossy();
            n.starts_with("wal-prealloc-") && n.ends_with(".tmp")
        })
        .collect()
}

/// Appends 200-transition batches with `sync` until `rolls` segments came zero-filled from the
/// background thread (bounded in time); returns what was appended.
fn log_onto_prepared_segments(wal: &Wal, rolls: u64) -> Vec<Batch> {
    let t0 = Instant::now();
    let mut out = Vec::new();
    while wal.stats().segments_preallocated < rolls {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "only {} of {rolls} segments came zero-filled: {:?}",
            wal.stats().segments_preallocated,
            wal.stats()
        );
        let b = pendulum(out.len() as u64, 200, 0, out.len() as u64);
        wal.append("t", &b).unwrap();
        out.push(b);
    }
    out
}

#[test]
fn zero_filled_segments_are_written_in_place_and_read_back_exactly() {
    let d = TempDir::new("prealloc");
    let seg_bytes = 256u64 << 10;
    let o = WalOptions {
        segment_bytes: seg_bytes,
        ..opts(true)
    };
    let (wal, _) = Wal::open(d.path(), o.clone()).unwrap();
    let mut expect = log_onto_prepared_segments(&wal, 3);
    let segs = segment_files(d.path());
    assert_eq!(segs, wal.segments());
    // The first segment grew as it was written; the log moved to a zero-filled one as soon as
    // one was ready. Those are full size, with zeros after their last record.
    assert!(fs::metadata(&segs[0]).unwrap().len() < seg_bytes);
    let full: Vec<&PathBuf> = segs
        .iter()
        .filter(|p| fs::metadata(p).unwrap().len() == seg_bytes)
        .collect();
    assert!(
        full.len() >= 3,
        "{} zero-filled of {}",
        full.len(),
        segs.len()
    );
    let last = segs.last().unwrap();
    assert!(full.contains(&last));
    assert_eq!(*fs::read(last).unwrap().last().unwrap(), 0);
    drop(wal);
    assert!(prealloc_files(d.path()).is_empty(), "an unused file stayed");

    // Everything comes back; the zero tails are no damage.
    let (wal, rec) = Wal::open(d.path(), o.clone()).unwrap();
    assert!(rec.tail.is_none() && rec.gaps.is_empty(), "{:?}", rec.tail);
    let got: Vec<&Batch> = rec.records.iter().map(|r| &r.batch).collect();
    assert_eq!(got, expect.iter().collect::<Vec<_>>());
    // The next append goes into the reopened zero-filled segment, after its last record.
    let extra = pendulum(7777, 50, 1, 1);
    assert_eq!(wal.append("t", &extra).unwrap(), expect.len() as u64 + 1);
    assert_eq!(wal.segments().last(), Some(last));
    drop(wal);
    assert_eq!(fs::metadata(last).unwrap().len(), seg_bytes);
    expect.push(extra);
    let (_, rec) = Wal::open(d.path(), o).unwrap();
    assert!(rec.tail.is_none() && rec.gaps.is_empty(), "{:?}", rec.tail);
    let got: Vec<&Batch> = rec.records.iter().map(|r| &r.batch).collect();
    assert_eq!(got, expect.iter().collect::<Vec<_>>());
}

#[test]
fn large_group_commits_get_no_zero_filled_segments_and_small_ones_get_them_again() {
    let d = TempDir::new("prealloc-gate");
    let o = WalOptions {
        segment_bytes: 4 << 20,
        ..opts(true)
    };
    let (wal, _) = Wal::open(d.path(), o.clone()).unwrap();
    // One append per group commit, each ~650 kB: over the limit, so no segment is zero-filled
    // ahead of use although the log rolls several times.
    let mut expect = Vec::new();
    for i in 0..24u64 {
        let b = pendulum(1000 + i, 12_000, 0, i);
        wal.append("t", &b).unwrap();
        expect.push(b);
    }
    let s = wal.stats();
    assert!(s.segments_created >= 4, "{s:?}");
    assert_eq!(s.segments_preallocated, 0, "{s:?}");
    assert!(prealloc_files(d.path()).is_empty());
    // Small groups again (200 transitions, ~11 kB): zero-filled segments come back.
    expect.extend(log_onto_prepared_segments(&wal, 2));
    drop(wal);
    let (_, rec) = Wal::open(d.path(), o).unwrap();
    assert!(rec.tail.is_none() && rec.gaps.is_empty(), "{:?}", rec.tail);
    let got: Vec<&Batch> = rec.records.iter().map(|r| &r.batch).collect();
    assert_eq!(got, expect.iter().collect::<Vec<_>>());
}

#[test]
fn damage_in_a_zero_filled_segment_is_cut_and_the_copy_leaves_out_the_zeros() {
    let d = TempDir::new("prealloc-damage");
    let seg_bytes = 256u64 << 10;
    let o = WalOptions {
        segment_bytes: seg_bytes,
        ..opts(true)
    };
    let (wal, _) = Wal::open(d.path(), o.clone()).unwrap();
    let batches = log_onto_prepared_segments(&wal, 3);
    drop(wal);
    let segs = segment_files(d.path());
    let k = segs
        .iter()
        .position(|p| fs::metadata(p).unwrap().len() == seg_bytes)
        .unwrap();
    assert!(
        k + 1 < segs.len(),
        "the damaged segment must not be the last"
    );
    let mut bytes = fs::read(&segs[k]).unwrap();
    let data_end = bytes.iter().rposition(|&b| b != 0).unwrap() + 1;
    assert!(data_end < bytes.len());
    bytes[30] ^= 0xff;
    fs::write(&segs[k], &bytes).unwrap();
    let first_bad: u64 = segs[k].file_name().unwrap().to_str().unwrap()[4..24]
        .parse()
        .unwrap();

    let (wal, rec) = Wal::open(d.path(), o.clone()).unwrap();
    let tail = rec.tail.clone().expect("damage must be reported");
    assert_eq!((tail.segment.clone(), tail.offset), (segs[k].clone(), 20));
    assert!(!tail.reason.is_torn(), "{tail}");
    assert_eq!(tail.quarantined.len(), segs.len() - k - 1);
    let saved = fs::read(tail.saved_to.as_ref().unwrap()).unwrap();
    assert_eq!(saved.len(), data_end - 20);
    assert_eq!(saved[..], bytes[20..data_end]);
    assert_eq!(rec.records.len() as u64, first_bad - 1);
    let got: Vec<&Batch> = rec.records.iter().map(|r| &r.batch).collect();
    assert_eq!(
        got,
        batches[..first_bad as usize - 1].iter().collect::<Vec<_>>()
    );
    assert_eq!(wal.append("t", &batches[0]).unwrap(), first_bad);
    drop(wal);
    let (_, rec) = Wal::open(d.path(), o).unwrap();
    assert!(rec.tail.is_none(), "{:?}", rec.tail);
    assert_eq!(rec.records.len() as u64, first_bad);
}

#[test]
fn a_crash_right_after_a_roll_leaves_an_empty_zero_filled_segment_that_is_used() {
    let src = TempDir::new("prealloc-empty-src");
    let (batches, seg, _, end) = small_log(src.path(), 4);
    let d = TempDir::new("prealloc-empty");
    let name = seg.file_name().unwrap().to_str().unwrap().to_string();
    fs::copy(&seg, d.join(&name)).unwrap();
    // The segment the log had just moved to: its header (first seq 5), then only zeros. A
    // temporary file being filled when the process died lies beside it.
    let mut next = b"MXWALSG1".to_vec();
    next.extend_from_slice(&5u64.to_le_bytes());
    let crc = crc32fast::hash(&next);
    next.extend_from_slice(&crc.to_le_bytes());
    next.resize(64 << 10, 0);
    let next_name = "wal-00000000000000000005.log";
    fs::write(d.join(next_name), &next).unwrap();
    fs::write(d.join("wal-prealloc-3.tmp"), vec![0u8; 4096]).unwrap();

    let o = opts(true);
    let (wal, rec) = Wal::open(d.path(), o.clone()).unwrap();
    assert!(prealloc_files(d.path()).is_empty(), "the leftover stayed");
    assert!(rec.tail.is_none() && rec.gaps.is_empty(), "{:?}", rec.tail);
    assert_eq!(rec.records.len(), 4);
    assert_eq!(rec.next_seq, 5);
    let fresh = pendulum(555, 30, 2, 2);
    assert_eq!(wal.append("t", &fresh).unwrap(), 5);
    assert_eq!(
        wal.segments(),
        vec![d.join(&name), d.join(next_name)],
        "the empty segment is written, not replaced"
    );
    drop(wal);
    assert_eq!(fs::read(d.join(&name)).unwrap().len(), end);
    assert_eq!(fs::metadata(d.join(next_name)).unwrap().len(), 64 << 10);
    let (_, rec) = Wal::open(d.path(), o).unwrap();
    assert!(rec.tail.is_none(), "{:?}", rec.tail);
    let got: Vec<&Batch> = rec.records.iter().map(|r| &r.batch).collect();
    let mut want: Vec<&Batch> = batches.iter().collect();
    want.push(&fresh);
    assert_eq!(got, want);
}

#[test]
fn garbage_on_disk_never_panics() {
    let seg = "wal-00000000000000000001.log";
    let mut header = b"MXWALSG1".to_vec();
    header.extend_from_slice(&1u64.to_le_bytes());
    let crc = crc32fast::hash(&header);
    header.extend_from_slice(&crc.to_le_bytes());
    let mut rng = Rng::seed(42);
    let mut cases: Vec<Vec<u8>> = Vec::new();
    for len in [0usize, 1, 7, 19, 20, 21, 100, 5000] {
        let noise: Vec<u8> = (0..len).map(|_| rng.next_u64() as u8).collect();
        cases.push(noise.clone());
        let mut h = header.clone();
        h.extend_from_slice(&noise);
        cases.push(h);
    }
    // A record header claiming an absurd length, and one claiming more than is there.
    for len in [u32::MAX, 1000] {
        let mut h = header.clone();
        h.extend_from_slice(&0x4D58_5752u32.to_le_bytes());
        h.extend_from_slice(&len.to_le_bytes());
        h.extend_from_slice(&[0xab; 40]);
        cases.push(h);
    }
    for bytes in &cases {
        let d = TempDir::new("garbage");
        fs::write(d.join(seg), bytes).unwrap();
        let (wal, rec) = Wal::open(d.path(), opts(false)).unwrap();
        assert!(rec.records.is_empty());
        assert_eq!(rec.tail.is_some(), bytes[..] != header[..]);
        let s = wal.append("t", &pendulum(1, 3, 0, 0)).unwrap();
        assert_eq!(s, 1);
        drop(wal);
        let (_, rec) = Wal::open(d.path(), opts(false)).unwrap();
        assert!(rec.tail.is_none());
        assert_eq!(rec.records.len(), 1);
    }

    // Random damage to a real log: what comes back is always a prefix of what was written.
    let src = TempDir::new("garbage-src");
    let (batches, seg_path, _, _) = small_log(src.path(), 4);
    let good = fs::read(&seg_path).unwrap();
    for round in 0..300 {
        let mut b = good.clone();
        for _ in 0..1 + rng.below(3) {
            let i = rng.below(b.len());
            b[i] = rng.next_u64() as u8;
        }
        if round % 3 == 0 {
            b.truncate(rng.below(b.len()));
        }
        let d = TempDir::new("garbage-rand");
        fs::write(d.join(seg), &b).unwrap();
        let (_, rec) = Wal::open(d.path(), opts(false)).unwrap();
        assert!(rec.records.len() <= batches.len());
        for (r, want) in rec.records.iter().zip(&batches) {
            assert_eq!(&r.batch, want);
        }
    }

    // Snapshots: garbage in place of the only snapshot means "none", reported.
    let d = TempDir::new("garbage-snap");
    fs::write(d.join("snapshot-000000000001.msnap"), &cases[13]).unwrap();
    fs::write(d.join("snapshot-000000000002.msnap"), b"MXSNAP01").unwrap();
    let report = load_latest_report(d.path()).unwrap();
    assert!(report.loaded.is_none());
    assert_eq!(report.skipped.len(), 2);
    assert!(load_latest(d.path()).unwrap().is_none());
}

#[test]
fn group_commit_16_threads_loses_nothing() {
    let d = TempDir::new("group");
    let (wal, _) = Wal::open(d.path(), opts(true)).unwrap();
    let wal = Arc::new(wal);
    let (threads, per) = (16u32, 25u64);
    let t0 = Instant::now();
    let handles: Vec<_> = (0..threads)
        .map(|t| {
            let wal = Arc::clone(&wal);
            std::thread::spawn(move || {
                (0..per)
                    .map(|i| {
                        let b = pendulum(t as u64 * 1000 + i, 256, t, i);
                        (wal.append("t", &b).unwrap(), t, i)
                    })
                    .collect::<Vec<_>>()
            })
        })
        .collect();
    let acks: Vec<(u64, u32, u64)> = handles
        .into_iter()
        .flat_map(|h| h.join().unwrap())
        .collect();
    let secs = t0.elapsed().as_secs_f64();
    let stats = wal.stats();
    let n = threads as u64 * per;
    println!(
        "group commit: {n} appends of 256 transitions from {threads} threads in {secs:.3}s = \
         {:.0} transitions/s, {} fsyncs ({:.1} appends per fsync)",
        (n * 256) as f64 / secs,
        stats.syncs,
        n as f64 / stats.syncs as f64
    );
    let seqs: HashSet<u64> = acks.iter().map(|a| a.0).collect();
    assert_eq!(seqs.len() as u64, n, "every seq unique");
    assert_eq!(seqs, (1..=n).collect());
    assert_eq!(stats.appends, n);
    assert!(
        stats.syncs < n,
        "no group commit: {} syncs for {n} appends",
        stats.syncs
    );
    drop(wal);

    let (_, rec) = Wal::open(d.path(), opts(true)).unwrap();
    assert!(rec.tail.is_none());
    assert_eq!(rec.records.len() as u64, n);
    let by_seq: HashMap<u64, (u32, u64)> = acks.iter().map(|&(s, t, i)| (s, (t, i))).collect();
    for r in &rec.records {
        let (t, i) = by_seq[&r.seq];
        assert_eq!(r.batch, pendulum(t as u64 * 1000 + i, 256, t, i));
    }
    // Each writer's records are in the log in the order it wrote them.
    let mut last: BTreeMap<u32, u64> = BTreeMap::new();
    for r in &rec.records {
        let (t, i) = by_seq[&r.seq];
        if let Some(prev) = last.insert(t, i) {
            assert!(i > prev);
        }
    }
}

/// Runs as the child of `sigkill_loses_no_acknowledged_insert` (does nothing otherwise):
/// appends from 4 threads forever and prints each ack.
#[test]
#[ignore = "the body of a child process that another test starts"]
fn child_inserter() {
    let Some(dir) = std::env::var_os("MAXENT_DURABILITY_CHILD") else {
        return;
    };
    let (wal, _) = Wal::open(PathBuf::from(dir), opts(true)).unwrap();
    let wal = Arc::new(wal);
    let out = Arc::new(Mutex::new(std::io::stdout()));
    // Bounded, in case the parent never kills it.
    let deadline = Instant::now() + Duration::from_secs(30);
    let handles: Vec<_> = (0..4u32)
        .map(|t| {
            let (wal, out) = (Arc::clone(&wal), Arc::clone(&out));
            std::thread::spawn(move || {
                for i in 0u64.. {
                    if Instant::now() > deadline {
                        return;
                    }
                    let b = pendulum(t as u64 * 1_000_000 + i, 256, t, i);
                    let seq = wal.append("t", &b).unwrap();
                    let mut o = out.lock().unwrap();
                    writeln!(o, "ack {seq} {t} {i}").unwrap();
                    o.flush().unwrap();
                }
            })
        })
        .collect();
    for h in handles {
        let _ = h.join();
    }
}

#[test]
fn sigkill_loses_no_acknowledged_insert() {
    let d = TempDir::new("kill");
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "child_inserter",
            "--exact",
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("MAXENT_DURABILITY_CHILD", d.path())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut acks: Vec<(u64, u32, u64)> = Vec::new();
    let parse = |l: &str| -> Option<(u64, u32, u64)> {
        let mut it = l.strip_prefix("ack ")?.split(' ');
        Some((
            it.next()?.parse().ok()?,
            it.next()?.parse().ok()?,
            it.next()?.parse().ok()?,
        ))
    };
    for line in lines.by_ref() {
        if let Some(a) = parse(&line.unwrap()) {
            acks.push(a);
            if acks.len() == 200 {
                break;
            }
        }
    }
    child.kill().unwrap(); // SIGKILL: no destructor, no flush
    child.wait().unwrap();
    // Acks already in the pipe were given before the kill too.
    acks.extend(lines.map_while(Result::ok).filter_map(|l| parse(&l)));
    assert!(acks.len() >= 200, "child acknowledged only {}", acks.len());

    let (_, rec) = Wal::open(d.path(), opts(true)).unwrap();
    if let Some(t) = &rec.tail {
        println!("after SIGKILL: {t}");
    }
    let logged: HashMap<u64, &WalRecord> = rec.records.iter().map(|r| (r.seq, r)).collect();
    for &(seq, t, i) in &acks {
        let r = logged
            .get(&seq)
            .unwrap_or_else(|| panic!("acknowledged seq {seq} missing"));
        assert_eq!(r.batch, pendulum(t as u64 * 1_000_000 + i, 256, t, i));
    }
    println!(
        "SIGKILL after {} acks: {} records in the log",
        acks.len(),
        rec.records.len()
    );
}

// ---------------------------------------------------------------------------------------------
// Snapshots + WAL: the caller's protocol, as the replay service runs it

struct Service {
    tables: Vec<Mutex<Table>>,
    wal: Arc<Wal>,
}

impl Service {
    fn insert(&self, i: usize, b: &Batch) -> u64 {
        let t = &self.tables[i];
        let name = t.lock().unwrap().name().to_string();
        let rec = self.wal.prepare(&name, b).unwrap(); // encode outside the lock
        let seq = {
            let mut t = t.lock().unwrap();
            let seq = self.wal.submit(rec).unwrap(); // seq order == table order
            t.insert(b).unwrap();
            seq
        };
        self.wal.wait_durable(seq).unwrap(); // then ack
        seq
    }

    fn sample(&self, i: usize, n: usize, rng: &mut Rng, out: &mut Batch) -> bool {
        let mut t = self.tables[i].lock().unwrap();
        if t.is_empty() {
            return false;
        }
        t.sample_uniform(n, rng, out).unwrap();
        self.wal.log_sampled(t.name(), n as u64).unwrap();
        true
    }

    /// Copies every table under its lock (all held together, so one covered_seq fits all);
    /// returns the copy and how long the locks were held.
    fn capture(&self) -> (u64, Vec<TableSnapshot>, Duration) {
        let guards: Vec<_> = self.tables.iter().map(|t| t.lock().unwrap()).collect();
        let t0 = Instant::now();
        let covered = self.wal.next_seq() - 1;
        let snaps = guards
            .iter()
            .map(|t| TableSnapshot::capture(t, serde_json::json!({"sampler": "uniform"})))
            .collect();
        (covered, snaps, t0.elapsed())
    }

    fn state(&self) -> Vec<TableState> {
        self.tables
            .iter()
            .map(|t| state_of(&t.lock().unwrap()))
            .collect()
    }
}

/// Restores tables from `snap_dir` + `wal_dir`; tables the snapshot lacks come from `fresh`.
fn restore(snap_dir: &Path, wal_dir: &Path, fresh: &[(&str, usize)]) -> (Vec<Table>, u64) {
    let loaded = load_latest(snap_dir).unwrap();
    let covered = loaded.as_ref().map(|l| l.0);
    let mut tables: Vec<Table> = fresh
        .iter()
        .map(|&(name, cap)| {
            loaded
                .as_ref()
                .and_then(|(_, s)| s.iter().find(|s| s.name == name))
                .map(|s| {
                    assert_eq!(s.extra["sampler"], "uniform");
                    s.restore().unwrap()
                })
                .unwrap_or_else(|| Table::new(name, PENDULUM, cap))
        })
        .collect();
    let (_, rec) = Wal::open(
        wal_dir,
        WalOptions {
            recover_after: covered,
            ..opts(false)
        },
    )
    .unwrap();
    assert!(rec.tail.is_none(), "{:?}", rec.tail);
    assert!(rec.gaps.is_empty(), "log misses {:?}", rec.gaps);
    let replayed = rec.records.len() as u64;
    for r in &rec.records {
        let t = tables.iter_mut().find(|t| t.name() == r.table).unwrap();
        r.apply(t).unwrap();
    }
    (tables, replayed)
}

#[test]
fn snapshot_plus_wal_restore_is_exact_under_concurrent_inserts_and_samples() {
    let wal_dir = TempDir::new("restore-wal");
    let snap_dir = TempDir::new("restore-snap");
    let layout = [("small", 3000usize), ("large", 200_000usize)];
    let o = WalOptions {
        segment_bytes: 256 << 10,
        ..opts(true)
    };
    let (wal, _) = Wal::open(wal_dir.path(), o).unwrap();
    let svc = Arc::new(Service {
        tables: layout
            .iter()
            .map(|&(n, c)| Mutex::new(Table::new(n, PENDULUM, c)))
            .collect(),
        wal: Arc::new(wal),
    });
    let stop = Arc::new(AtomicBool::new(false));
    let inserters: Vec<_> = (0..3u32)
        .map(|a| {
            let svc = Arc::clone(&svc);
            std::thread::spawn(move || {
                for i in 0..80u64 {
                    let b = pendulum(a as u64 * 10_000 + i, 1 + (i as usize * 53) % 256, a, i);
                    svc.insert((i as usize + a as usize) % 2, &b);
                }
            })
        })
        .collect();
    let sampler = {
        let (svc, stop) = (Arc::clone(&svc), Arc::clone(&stop));
        std::thread::spawn(move || {
            let (mut rng, mut out, mut n) = (Rng::seed(7), Batch::default(), 0u64);
            while !stop.load(Ordering::Relaxed) {
                if svc.sample(rng.below(2), 64, &mut rng, &mut out) {
                    n += 1;
                }
                std::thread::sleep(Duration::from_micros(200));
            }
            n
        })
    };
    // Snapshots while inserts and samples go on.
    let snapshotter = Snapshotter::new(snap_dir.path()).unwrap();
    let mut snapshots = 0;
    let mut max_hold = Duration::ZERO;
    while inserters.iter().any(|h| !h.is_finished()) {
        std::thread::sleep(Duration::from_millis(30));
        let (covered, snaps, held) = svc.capture();
        max_hold = max_hold.max(held);
        snapshotter.submit(covered, snaps).unwrap();
        let done = snapshotter.wait().unwrap().unwrap();
        assert_eq!(done.covered_seq, covered);
        svc.wal.truncate_before(done.wal_keep_from).unwrap();
        snapshots += 1;
    }
    for h in inserters {
        h.join().unwrap();
    }
    // A few more inserts after the last snapshot, so the log has something to replay.
    for i in 0..5 {
        svc.insert(i % 2, &pendulum(900 + i as u64, 100, 7, i as u64));
    }
    stop.store(true, Ordering::Relaxed);
    let samples = sampler.join().unwrap();
    svc.wal.sync().unwrap();
    let before = svc.state();
    assert!(snapshots >= 1 && samples > 0);
    assert!(before.iter().all(|s| s.4 > 0), "both tables sampled");
    assert_eq!(before[0].2, 3000, "small table evicted");
    let segs_left = segment_files(wal_dir.path()).len();

    // "Kill": no orderly shutdown of the log.
    let svc = Arc::into_inner(svc).unwrap();
    std::mem::forget(svc.wal);

    let (tables, replayed) = restore(snap_dir.path(), wal_dir.path(), &layout);
    let after: Vec<TableState> = tables.iter().map(state_of).collect();
    println!(
        "restore: {snapshots} snapshots (tables locked at most {:?}), {segs_left} WAL segments \
         left, {replayed} records replayed, {samples} sample calls",
        max_hold
    );
    assert!(replayed >= 5);
    assert_eq!(after, before);
}

#[test]
fn corrupt_newest_snapshot_falls_back_to_the_older_one() {
    let wal_dir = TempDir::new("fallback-wal");
    let snap_dir = TempDir::new("fallback-snap");
    let layout = [("t", 500usize)];
    let o = WalOptions {
        segment_bytes: 16 << 10,
        ..opts(false)
    };
    let (wal, _) = Wal::open(wal_dir.path(), o).unwrap();
    let svc = Service {
        tables: vec![Mutex::new(Table::new("t", PENDULUM, 500))],
        wal: Arc::new(wal),
    };
    let (mut rng, mut out) = (Rng::seed(3), Batch::default());
    let mut covered = Vec::new();
    for round in 0..3u64 {
        for i in 0..20 {
            svc.insert(0, &pendulum(round * 100 + i, 40, 0, i));
            svc.sample(0, 32, &mut rng, &mut out);
        }
        if round < 2 {
            let (c, snaps, _) = svc.capture();
            write_snapshot(snap_dir.path(), c, &snaps).unwrap();
            covered.push(c);
            let keep = wal_truncation_point(snap_dir.path()).unwrap();
            assert_eq!(keep, covered[0] + 1, "WAL kept for the older snapshot");
            svc.wal.truncate_before(keep).unwrap();
        }
    }
    svc.wal.sync().unwrap();
    let before = svc.state();
    drop(svc);
    assert_eq!(load_latest(snap_dir.path()).unwrap().unwrap().0, covered[1]);
    let mut files: Vec<PathBuf> = fs::read_dir(snap_dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert_eq!(files.len(), 2);
    let newest = files[1].clone();
    let good = fs::read(&newest).unwrap();

    // A flipped byte in the newest snapshot.
    let mut bad = good.clone();
    let mid = bad.len() / 2;
    bad[mid] ^= 0x20;
    fs::write(&newest, &bad).unwrap();
    let report = load_latest_report(snap_dir.path()).unwrap();
    assert_eq!(report.loaded.as_ref().unwrap().covered_seq, covered[0]);
    assert_eq!(report.skipped.len(), 1);
    assert!(
        report.skipped[0].reason.contains("checksum"),
        "{}",
        report.skipped[0].reason
    );
    let (tables, replayed) = restore(snap_dir.path(), wal_dir.path(), &layout);
    assert!(replayed > 40);
    assert_eq!(tables.iter().map(state_of).collect::<Vec<_>>(), before);

    // A newest snapshot cut short.
    fs::write(&newest, &good[..good.len() - 9]).unwrap();
    let report = load_latest_report(snap_dir.path()).unwrap();
    assert_eq!(report.loaded.unwrap().covered_seq, covered[0]);
    let (tables, _) = restore(snap_dir.path(), wal_dir.path(), &layout);
    assert_eq!(tables.iter().map(state_of).collect::<Vec<_>>(), before);

    // Both damaged: no snapshot, and the log says it cannot restore alone.
    fs::write(&files[0], b"junk").unwrap();
    let report = load_latest_report(snap_dir.path()).unwrap();
    assert!(report.loaded.is_none());
    assert_eq!(report.skipped.len(), 2);
    let (_, rec) = Wal::open(wal_dir.path(), opts(false)).unwrap();
    assert_eq!(rec.gaps.first().map(|g| g.0), Some(1), "{:?}", rec.gaps);
}

// ---------------------------------------------------------------------------------------------
// Measurements

#[test]
#[ignore]
fn bench_append_throughput() {
    for sync in [true, false] {
        for threads in [1u32, 4, 16] {
            let d = TempDir::new("bench-append");
            let (wal, _) = Wal::open(d.path(), opts(sync)).unwrap();
            let wal = Arc::new(wal);
            let batches: Arc<Vec<Batch>> =
                Arc::new((0..16).map(|i| pendulum(i, 256, i as u32, 0)).collect());
            let deadline = Duration::from_secs(2);
            let t0 = Instant::now();
            let hs: Vec<_> = (0..threads)
                .map(|t| {
                    let (wal, batches) = (Arc::clone(&wal), Arc::clone(&batches));
                    std::thread::spawn(move || {
                        let mut n = 0u64;
                        while t0.elapsed() < deadline {
                            wal.append("t", &batches[t as usize % 16]).unwrap();
                            n += 1;
                        }
                        n
                    })
                })
                .collect();
            let appends: u64 = hs.into_iter().map(|h| h.join().unwrap()).sum();
            let secs = t0.elapsed().as_secs_f64();
            let s = wal.stats();
            println!(
                "append sync={sync} threads={threads:2}: {:>9.0} transitions/s, {:>6.0} appends/s, \
                 {:>6.0} write rounds/s (fsyncs when sync), {:.1} appends per round, {:.1} MB/s",
                (appends * 256) as f64 / secs,
                appends as f64 / secs,
                s.syncs as f64 / secs,
                appends as f64 / s.syncs as f64,
                s.bytes_written as f64 / secs / 1e6
            );
        }
    }
}

#[test]
#[ignore]
fn bench_snapshot_1m() {
    let n = 1_000_000;
    let mut table = Table::new("pendulum", PENDULUM, n);
    for i in 0..(n / 1000) as u64 {
        table.insert(&pendulum(i, 1000, 0, i)).unwrap();
    }
    let t0 = Instant::now();
    let snap = TableSnapshot::capture(&table, serde_json::Value::Null);
    let capture = t0.elapsed();
    let t0 = Instant::now();
    let cloned = snap.contents.clone();
    let clone = t0.elapsed();
    drop(cloned);
    let d = TempDir::new("bench-snap");
    let t0 = Instant::now();
    let path = write_snapshot(d.path(), 1000, std::slice::from_ref(&snap)).unwrap();
    let write = t0.elapsed();
    let bytes = fs::metadata(&path).unwrap().len();
    let t0 = Instant::now();
    let (_, back) = maxent_replay::snapshot::read_snapshot(&path).unwrap();
    let read = t0.elapsed();
    let t0 = Instant::now();
    let restored = back[0].restore().unwrap();
    let restore = t0.elapsed();
    assert_eq!(restored.len(), n);
    println!(
        "snapshot of {n} Pendulum transitions: capture under lock (Table::contents) {capture:?} \
         (a plain Batch clone: {clone:?}); background write + fsync + rename {write:?} for \
         {:.1} MB ({:.0} MB/s); read + verify {read:?}; restore into a table {restore:?}",
        bytes as f64 / 1e6,
        bytes as f64 / 1e6 / write.as_secs_f64()
    );
}
