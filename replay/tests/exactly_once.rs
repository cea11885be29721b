//! Exactly-once inserts through the service: a tagged batch resent any number of times — at
//! once, after a restart that replays it from the log, after one that restores it from a
//! snapshot, from threads racing each other — is stored once; an older epoch is fenced; the
//! producer entries survive restarts; untagged inserts keep at-least-once behaviour.

use maxent_replay::config::{ReplayConfig, TableConfig};
use maxent_replay::error::ReplayError;
use maxent_replay::producers::ProducerTag;
use maxent_replay::service::Replay;
use std::path::Path;
use std::sync::Arc;

mod common;
use common::{numbered as batch, TempDir};

fn open(dir: &Path) -> Replay {
    let mut t = TableConfig::new("replay", 3, 1);
    t.capacity = 10_000;
    let mut cfg = ReplayConfig::single(t);
    cfg.sync = false;
    Replay::open(cfg, dir).unwrap().0
}

fn tag(id: &str, epoch: u64, seq: u64) -> ProducerTag {
    ProducerTag {
        id: id.into(),
        epoch,
        seq,
    }
}

/// How many times each first-observation value is held.
fn multiplicity(r: &Replay) -> std::collections::BTreeMap<u64, usize> {
    let held = r.contents("replay").unwrap();
    let mut m = std::collections::BTreeMap::new();
    for i in 0..held.len() {
        *m.entry(held.get(i).obs[0] as u64).or_insert(0) += 1;
    }
    m
}

#[test]
fn resends_are_stored_once_across_log_and_snapshot_restarts() {
    let dir = TempDir::new("exactly-once-restarts");
    {
        let r = open(dir.path());
        let first = r
            .insert_tagged("replay", &batch(0, 10), Some(&tag("a", 7, 1)), None)
            .unwrap();
        assert!(!first.duplicate);
        let again = r
            .insert_tagged("replay", &batch(0, 10), Some(&tag("a", 7, 1)), None)
            .unwrap();
        assert!(again.duplicate);
        assert_eq!(
            again.seq, first.seq,
            "a duplicate names the first copy's seq"
        );
        r.insert_tagged("replay", &batch(10, 10), Some(&tag("a", 7, 2)), None)
            .unwrap();
        assert_eq!(r.duplicate_inserts(), 1);
        assert_eq!(r.info()[0].inserted, 20);
    }
    // Restart: the entries come back from the log alone.
    {
        let r = open(dir.path());
        let d = r
            .insert_tagged("replay", &batch(10, 10), Some(&tag("a", 7, 2)), None)
            .unwrap();
        assert!(d.duplicate, "a resend after a restart was stored again");
        r.insert_tagged("replay", &batch(20, 10), Some(&tag("a", 7, 3)), None)
            .unwrap();
        r.checkpoint(true).unwrap();
        // Written after the snapshot: in the log only.
        r.insert_tagged("replay", &batch(30, 10), Some(&tag("b", 1, 1)), None)
            .unwrap();
    }
    // Restart: "a" comes from the snapshot, "b" from the log above it.
    let r = open(dir.path());
    for (from, t) in [
        (20, tag("a", 7, 3)),
        (0, tag("a", 7, 1)),
        (30, tag("b", 1, 1)),
    ] {
        assert!(
            r.insert_tagged("replay", &batch(from, 10), Some(&t), None)
                .unwrap()
                .duplicate,
            "{t:?} stored again"
        );
    }
    let m = multiplicity(&r);
    assert_eq!(m.len(), 40);
    assert!(m.values().all(|&c| c == 1), "{m:?}");
    assert_eq!(r.info()[0].inserted, 40);
}

#[test]
fn an_older_epoch_is_fenced_and_a_newer_one_starts_over() {
    let dir = TempDir::new("exactly-once-epochs");
    let r = open(dir.path());
    r.insert_tagged("replay", &batch(0, 5), Some(&tag("a", 100, 1)), None)
        .unwrap();
    r.insert_tagged("replay", &batch(5, 5), Some(&tag("a", 100, 2)), None)
        .unwrap();
    // The restarted producer: a newer epoch, numbering from 1 again.
    let n = r
        .insert_tagged("replay", &batch(10, 5), Some(&tag("a", 200, 1)), None)
        .unwrap();
    assert!(!n.duplicate);
    // The old incarnation, still running somewhere, is refused.
    match r.insert_tagged("replay", &batch(15, 5), Some(&tag("a", 100, 3)), None) {
        Err(ReplayError::FailedPrecondition(m)) => assert!(m.contains("fenced"), "{m}"),
        other => panic!("old epoch accepted: {other:?}"),
    }
    // Bad tags are refused before anything is logged.
    for bad in [tag("", 1, 1), tag("a", 300, 0), tag(&"x".repeat(257), 1, 1)] {
        assert!(matches!(
            r.insert_tagged("replay", &batch(99, 1), Some(&bad), None),
            Err(ReplayError::InvalidArgument(_))
        ));
    }
    assert_eq!(r.info()[0].inserted, 15);
    // Untagged inserts are not deduplicated (at least once).
    r.insert("replay", &batch(50, 5), None).unwrap();
    r.insert("replay", &batch(50, 5), None).unwrap();
    assert_eq!(r.info()[0].inserted, 25);
}

#[test]
fn racing_resends_of_the_same_batches_store_each_once() {
    let dir = TempDir::new("exactly-once-race");
    let r = Arc::new(open(dir.path()));
    // Four threads each send producer p's batches 1..=50 (all four the same ones), as a client
    // that reconnected while its first stream was still being served might.
    let threads: Vec<_> = (0..4)
        .map(|_| {
            let r = r.clone();
            std::thread::spawn(move || {
                let mut dups = 0;
                for p in 0..3u64 {
                    for s in 1..=50u64 {
                        let from = p * 1000 + s * 10;
                        let t = tag(&format!("p{p}"), 1, s);
                        if r.insert_tagged("replay", &batch(from, 10), Some(&t), None)
                            .unwrap()
                            .duplicate
                        {
                            dups += 1;
                        }
                    }
                }
                dups
            })
        })
        .collect();
    let dups: usize = threads.into_iter().map(|t| t.join().unwrap()).sum();
    assert_eq!(dups, 3 * 3 * 50, "each batch stored by exactly one thread");
    let m = multiplicity(&r);
    assert_eq!(m.len(), 3 * 50 * 10);
    assert!(m.values().all(|&c| c == 1));
}
