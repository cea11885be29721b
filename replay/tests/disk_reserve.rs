//! The free-space reserve: with less than `min_free_bytes` free on the data dir's file system,
//! inserts are refused with RESOURCE_EXHAUSTED and change nothing, sampling goes on, and inserts
//! resume once there is room. (A real full volume under a container: tests/compose_cluster.rs.)

use maxent_replay::config::{ReplayConfig, TableConfig};
use maxent_replay::error::ReplayError;
use maxent_replay::service::Replay;
use std::path::Path;

mod common;
use common::{numbered, TempDir};

fn open(dir: &Path, min_free_bytes: u64) -> Replay {
    let mut cfg = ReplayConfig::single(TableConfig::new("replay", 3, 1));
    cfg.sync = false;
    cfg.min_free_bytes = min_free_bytes;
    Replay::open(cfg, dir).unwrap().0
}

#[test]
fn under_the_reserve_inserts_are_refused_and_sampling_goes_on() {
    let dir = TempDir::new("disk-reserve");
    {
        let r = open(dir.path(), 0);
        r.insert("replay", &numbered(0, 50), None).unwrap();
    }
    // No file system has u64::MAX bytes free: the reserve is never met.
    {
        let r = open(dir.path(), u64::MAX);
        match r.insert("replay", &numbered(0, 10), None) {
            Err(ReplayError::ResourceExhausted(m)) => {
                assert!(m.contains("free") && m.contains("sampling goes on"), "{m}")
            }
            other => panic!("insert under the reserve: {other:?}"),
        }
        assert_eq!(
            r.info()[0].inserted,
            50,
            "a refused insert changed the table"
        );
        let s = r.sample("replay", 32, None).unwrap();
        assert_eq!(s.batch.len(), 32);
    }
    // Room again: inserts go on, and nothing refused was logged.
    let r = open(dir.path(), 1);
    assert_eq!(r.info()[0].inserted, 50);
    r.insert("replay", &numbered(0, 10), None).unwrap();
    assert_eq!(r.info()[0].inserted, 60);
}
