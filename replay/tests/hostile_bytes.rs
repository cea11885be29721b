//! Hostile bytes against every reader of stored or received transitions: the write-ahead log's
//! recovery, the snapshot reader, the batch codec and the wire conversion. Seeded property
//! loops (our own `Rng`, so a failure names the seed and the trial): arbitrary garbage,
//! truncations, bit flips, overwritten ranges and appended junk never panic, and whatever a
//! reader accepts is exactly what was written — the log hands back a prefix of the records
//! written, in order and bit-identical, a snapshot is the one written or an error — never a
//! transition that was not written.

use std::fs;
use std::path::PathBuf;

use maxent_core::batch::{Batch, BatchSpec, Transition};
use maxent_core::rng::Rng;
use maxent_replay::snapshot::{read_snapshot, write_snapshot, TableSnapshot};
use maxent_replay::wal::{decode_batch, encode_batch, Wal, WalOptions};
use maxent_replay::Table;

mod common;
use common::TempDir;

const SPEC: BatchSpec = BatchSpec {
    obs_dim: 3,
    act_dim: 1,
};

fn batch(seed: u64, n: usize) -> Batch {
    let mut rng = Rng::seed(seed);
    let mut b = Batch::with_capacity(SPEC, n);
    for i in 0..n {
        b.push(&Transition {
            obs: rng.normal_vec_f32(3),
            action: vec![rng.uniform_in(-2.0, 2.0) as f32],
            reward: -(rng.uniform() as f32) * 16.0,
            next_obs: rng.normal_vec_f32(3),
            terminated: i % 7 == 6,
            truncated: i % 5 == 4,
            actor_id: seed as u32,
            episode_id: seed,
            policy_version: i as u64,
        });
    }
    b
}

/// One of the ways bytes get damaged, chosen and placed by `rng`.
fn mutate(good: &[u8], rng: &mut Rng) -> Vec<u8> {
    let mut b = good.to_vec();
    match rng.below(5) {
        // Cut short anywhere.
        0 => b.truncate(rng.below(good.len() + 1)),
        // A few bit flips.
        1 => {
            for _ in 0..1 + rng.below(8) {
                let i = rng.below(b.len());
                b[i] ^= 1 << rng.below(8);
            }
        }
        // A range overwritten with garbage.
        2 => {
            let at = rng.below(b.len());
            let len = (1 + rng.below(64)).min(b.len() - at);
            for x in &mut b[at..at + len] {
                *x = rng.below(256) as u8;
            }
        }
        // Junk appended.
        3 => b.extend((0..1 + rng.below(256)).map(|_| rng.below(256) as u8)),
        // Nothing but garbage, of any length.
        _ => {
            b = (0..rng.below(2 * good.len() + 1))
                .map(|_| rng.below(256) as u8)
                .collect()
        }
    }
    b
}

/// Every batch a checked reader returns must have consistent column lengths.
fn consistent(b: &Batch) -> bool {
    let n = b.len();
    b.obs.len() == n * b.obs_dim
        && b.action.len() == n * b.act_dim
        && b.next_obs.len() == n * b.obs_dim
        && b.reward.len() == n
        && b.terminated.len() == n
        && b.truncated.len() == n
}

#[test]
fn damaged_logs_recover_a_prefix_of_what_was_written() {
    let d = TempDir::new("wal");
    let written_dir = d.path().join("written");
    let opts = WalOptions {
        sync: false,
        ..WalOptions::default()
    };
    let written: Vec<Batch> = (0..12)
        .map(|i| batch(i, 1 + (i as usize * 5) % 17))
        .collect();
    {
        let (wal, rec) = Wal::open(&written_dir, opts.clone()).unwrap();
        assert!(rec.records.is_empty());
        for b in &written {
            wal.append("replay", b).unwrap();
        }
        wal.sync().unwrap();
    }
    let segments: Vec<PathBuf> = fs::read_dir(&written_dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "log"))
        .collect();
    assert_eq!(segments.len(), 1, "{segments:?}");
    let name = segments[0].file_name().unwrap().to_owned();
    let good = fs::read(&segments[0]).unwrap();
    let mut rng = Rng::seed(20261217);
    let (mut damaged, mut cut) = (0, 0);
    for trial in 0..300 {
        let dir = d.path().join(format!("t{trial}"));
        fs::create_dir_all(&dir).unwrap();
        let bytes = mutate(&good, &mut rng);
        fs::write(dir.join(&name), &bytes).unwrap();
        // Recovery may refuse the directory (a bad header) but must not panic; what it hands
        // back is records 1..=k exactly as written.
        if let Ok((_, rec)) = Wal::open(&dir, opts.clone()) {
            for (i, r) in rec.records.iter().enumerate() {
                assert_eq!(r.seq, i as u64 + 1, "trial {trial}: seq order");
                assert_eq!(r.table, "replay", "trial {trial}");
                assert!(consistent(&r.batch), "trial {trial}");
                assert_eq!(
                    r.batch, written[i],
                    "trial {trial}: record {} differs",
                    r.seq
                );
            }
            if rec.records.len() < written.len() {
                cut += 1;
            }
        }
        if bytes != good {
            damaged += 1;
        }
        let _ = fs::remove_dir_all(&dir);
    }
    // The loop exercised damage, and damage cost records (a check that cannot pass vacuously).
    assert!(damaged > 250 && cut > 150, "damaged {damaged}, cut {cut}");
}

#[test]
fn damaged_snapshots_are_refused_or_read_exactly() {
    let d = TempDir::new("snap");
    let mut t = Table::new("replay", SPEC, 64);
    for i in 0..5 {
        t.insert(&batch(100 + i, 20)).unwrap();
    }
    let snap = TableSnapshot::capture(&t, serde_json::json!({"sampler": "uniform"}));
    let path = write_snapshot(d.path().join("snaps"), 42, std::slice::from_ref(&snap)).unwrap();
    let good = fs::read(&path).unwrap();
    let (seq, back) = read_snapshot(&path).unwrap();
    assert_eq!((seq, &back[..]), (42, std::slice::from_ref(&snap)));
    let mut rng = Rng::seed(7);
    let mut refused = 0;
    for trial in 0..300 {
        let bytes = mutate(&good, &mut rng);
        let p = d.path().join(format!("t{trial}.snap"));
        fs::write(&p, &bytes).unwrap();
        match read_snapshot(&p) {
            Ok((seq, tables)) => {
                assert_eq!(seq, 42, "trial {trial}");
                assert_eq!(
                    tables,
                    vec![snap.clone()],
                    "trial {trial}: a changed snapshot read"
                );
            }
            Err(_) => refused += 1,
        }
        let _ = fs::remove_file(&p);
    }
    assert!(
        refused > 280,
        "only {refused} of 300 damaged snapshots refused"
    );
}

#[test]
fn codec_and_wire_decoders_never_panic_and_stay_consistent() {
    use maxent_proto::convert::{from_wire, to_wire};
    use prost::Message;
    let good_batch = batch(9, 13);
    let mut good = Vec::new();
    encode_batch(&mut good, &good_batch).unwrap();
    assert_eq!(decode_batch(&good).unwrap(), good_batch);
    let wire = to_wire(&good_batch).encode_to_vec();
    let mut rng = Rng::seed(11);
    let (mut codec_ok, mut wire_ok) = (0, 0);
    for _ in 0..2000 {
        // The codec carries no checksum (the log's records and the snapshot file do): a
        // damaged encoding may decode, but only into a batch whose columns fit together.
        if let Ok(b) = decode_batch(&mutate(&good, &mut rng)) {
            assert!(consistent(&b));
            codec_ok += 1;
        }
        let bytes = mutate(&wire, &mut rng);
        if let Ok(msg) = maxent_proto::v1::TransitionBatch::decode(&bytes[..]) {
            if let Ok(b) = from_wire(&msg) {
                assert!(consistent(&b));
                wire_ok += 1;
            }
        }
    }
    // Some damage is survivable (a flipped float), most is not.
    assert!(codec_ok < 2000 && wire_ok < 2000, "{codec_ok} {wire_ok}");
}
