//! Samplers and the rate limiter, end to end through the public API: the sum-tree against brute
//! force, prioritized frequencies and importance weights, FIFO order, max times sampled, and the
//! blocking behaviour of `LimitedTable` under real threads. Throughput figures are in the
//! `#[ignore]` test `throughput` (`cargo test --release -p maxent-replay --test sampling --
//! --ignored --nocapture`).

use maxent_core::batch::{Batch, BatchSpec};
use maxent_core::rng::Rng;
use maxent_replay::limiter::{Blocked, LimitError, LimitedTable, RateLimiterConfig};
use maxent_replay::sampler::{SamplerKind, SumTree};
use maxent_replay::table::{Table, TableError};
use std::sync::Arc;
use std::thread;
use std::time::{Duration, Instant};

const SPEC: BatchSpec = BatchSpec {
    obs_dim: 3,
    act_dim: 1,
};

/// Transitions `from..from + n`, transition i with reward i (and obs[0] = i).
fn batch(from: u64, n: usize) -> Batch {
    let mut b = Batch::with_capacity(SPEC, n);
    for i in from..from + n as u64 {
        let x = i as f32;
        b.obs.extend_from_slice(&[x, 0.5, -0.5]);
        b.action.push(0.1);
        b.reward.push(x);
        b.next_obs.extend_from_slice(&[x + 1.0, 0.5, -0.5]);
        b.terminated.push(false);
        b.truncated.push(i % 200 == 199);
        b.actor_id.push(0);
        b.episode_id.push(i / 200);
        b.policy_version.push(0);
    }
    b
}

fn in_secs(s: u64) -> Option<Instant> {
    Some(Instant::now() + Duration::from_secs(s))
}

#[test]
fn sum_tree_matches_brute_force() {
    let mut rng = Rng::seed(11);
    for len in [1, 2, 7, 1000] {
        let mut tree = SumTree::new(len);
        let mut brute = vec![0.0f64; len];
        for step in 0..5000 {
            if step % 50 == 0 {
                // A run update as inserts do it.
                let start = rng.below(len);
                let count = rng.below(len - start + 1);
                let v = rng.uniform() * 3.0;
                tree.fill(start, count, v);
                brute[start..start + count].fill(v);
            } else {
                let i = rng.below(len);
                // Some zeros, some spread-out magnitudes.
                let v = if rng.uniform() < 0.1 {
                    0.0
                } else {
                    rng.uniform().powi(3) * 10.0
                };
                tree.set(i, v);
                brute[i] = v;
            }
        }
        let total: f64 = brute.iter().sum();
        assert!(
            (tree.total() - total).abs() <= 1e-9 * total.max(1.0),
            "len {len}: tree {} brute {total}",
            tree.total()
        );
        for (i, &b) in brute.iter().enumerate() {
            assert_eq!(tree.get(i), b);
        }
        // Prefix search: the found leaf's cumulative range holds u.
        let prefix: Vec<f64> = brute
            .iter()
            .scan(0.0, |acc, &v| {
                *acc += v;
                Some(*acc)
            })
            .collect();
        for _ in 0..2000 {
            let u = rng.uniform() * tree.total();
            let i = tree.find(u).unwrap();
            assert!(brute[i] > 0.0, "found a zero leaf");
            let lo = if i == 0 { 0.0 } else { prefix[i - 1] };
            let tol = 1e-9 * total;
            assert!(
                lo - tol <= u && u < prefix[i] + tol,
                "u {u} not in leaf {i}: [{lo}, {})",
                prefix[i]
            );
        }
    }
}

#[test]
fn prioritized_frequencies_match_priorities() {
    let alpha = 0.7;
    let kind = SamplerKind::Prioritized {
        alpha,
        beta: 0.5,
        eps: 0.0,
    };
    // Capacity 16 with 8 held after wrapping, so slots and keys differ.
    let mut t = Table::with_sampler("per", SPEC, 16, kind, None).unwrap();
    t.insert(&batch(0, 20)).unwrap();
    let keys: Vec<u64> = (12..20).collect();
    // Priorities 1..8 on the newest 8; the 8 oldest get priority 0 (never drawn).
    let prios: Vec<f64> = (1..=8).map(|p| p as f64).collect();
    assert_eq!(t.update_priorities(&keys, &prios).unwrap(), 8);
    assert_eq!(
        t.update_priorities(&(4..12).collect::<Vec<_>>(), &[0.0; 8])
            .unwrap(),
        8
    );
    let mass: Vec<f64> = prios.iter().map(|p| p.powf(alpha)).collect();
    let z: f64 = mass.iter().sum();
    let want: Vec<f64> = mass.iter().map(|m| m / z).collect();

    let mut rng = Rng::seed(5);
    let mut out = Batch::default();
    let mut counts = [0u64; 8];
    let (batches, n) = (400, 250);
    for _ in 0..batches {
        let info = t.sample(n, &mut rng, &mut out).unwrap();
        assert_eq!(out.weights.len(), n);
        for (k, p) in info.keys.iter().zip(&info.probabilities) {
            assert!((12..20).contains(k), "drew zero-priority key {k}");
            let j = (*k - 12) as usize;
            assert!((p - want[j]).abs() < 1e-12);
            counts[j] += 1;
        }
    }
    let total = (batches * n) as f64;
    let chi2: f64 = counts
        .iter()
        .zip(&want)
        .map(|(&c, &p)| (c as f64 - total * p).powi(2) / (total * p))
        .sum();
    // 7 degrees of freedom: P(χ² > 24.3) = 0.001. Stratified draws only lower the statistic.
    assert!(chi2 < 24.3, "chi2 {chi2}, counts {counts:?}, want {want:?}");
    assert_eq!(t.sampled(), total as u64);
}

#[test]
fn importance_weights_by_hand() {
    // Priorities 1, 2, 3, 4 with α = 1: P = 0.1, 0.2, 0.3, 0.4; N = 4, β = 0.5.
    let kind = SamplerKind::Prioritized {
        alpha: 1.0,
        beta: 0.5,
        eps: 0.0,
    };
    let mut t = Table::with_sampler("per", SPEC, 4, kind, None).unwrap();
    t.insert(&batch(0, 4)).unwrap();
    t.update_priorities(&[0, 1, 2, 3], &[1.0, 2.0, 3.0, 4.0])
        .unwrap();
    let mut out = Batch::default();
    // A batch of 10 cuts the mass into segments of 1: segment k holds the leaf whose cumulative
    // range [0,1) [1,3) [3,6) [6,10) contains it, so the keys are fixed: 0, 1,1, 2,2,2, 3,3,3,3.
    let info = t.sample(10, &mut Rng::seed(9), &mut out).unwrap();
    assert_eq!(info.keys, vec![0, 1, 1, 2, 2, 2, 3, 3, 3, 3]);
    let w = |p: f64| (4.0 * p).powf(-0.5);
    let w_max = w(0.1);
    for ((k, p), got) in info.keys.iter().zip(&info.probabilities).zip(&out.weights) {
        let want_p = (*k + 1) as f64 / 10.0;
        assert!((p - want_p).abs() < 1e-12);
        let want_w = w(want_p) / w_max;
        assert!(
            (*got as f64 - want_w).abs() < 1e-6,
            "key {k}: {got} vs {want_w}"
        );
    }
    // By hand: key 3 has w = (1.6)^-0.5 / (0.4)^-0.5 = 0.5.
    assert!((out.weights[9] - 0.5).abs() < 1e-6);
    // Annealing β to 0 switches the correction off.
    t.set_beta(0.0).unwrap();
    t.sample(10, &mut Rng::seed(9), &mut out).unwrap();
    assert!(out.weights.iter().all(|&w| w == 1.0));
}

#[test]
fn fifo_is_a_queue_with_max_times_sampled_one() {
    let mut t = Table::with_sampler("q", SPEC, 8, SamplerKind::Fifo, Some(1)).unwrap();
    t.insert(&batch(0, 5)).unwrap();
    let mut rng = Rng::seed(0);
    let mut out = Batch::default();
    let info = t.sample(3, &mut rng, &mut out).unwrap();
    assert_eq!(info.keys, vec![0, 1, 2]);
    assert_eq!(out.reward, vec![0.0, 1.0, 2.0]);
    assert_eq!(t.len(), 2);
    t.insert(&batch(5, 6)).unwrap();
    // 8 slots, 2 freed at the front: nothing held was evicted.
    assert_eq!(t.len(), 8);
    assert_eq!(
        t.sample(4, &mut rng, &mut out).unwrap().keys,
        vec![3, 4, 5, 6]
    );
    assert_eq!(
        t.sample(4, &mut rng, &mut out).unwrap().keys,
        vec![7, 8, 9, 10]
    );
    assert!(t.is_empty());
    assert!(matches!(
        t.sample(1, &mut rng, &mut out),
        Err(TableError::Empty { .. })
    ));
    // Eviction in a queue drops the oldest unread.
    t.insert(&batch(11, 10)).unwrap();
    assert_eq!(t.oldest_key(), Some(13));
    assert_eq!(t.sample(2, &mut rng, &mut out).unwrap().keys, vec![13, 14]);
}

#[test]
fn fifo_with_max_times_two_reads_each_twice_oldest_first() {
    let mut t = Table::with_sampler("q", SPEC, 8, SamplerKind::Fifo, Some(2)).unwrap();
    t.insert(&batch(0, 4)).unwrap();
    let mut rng = Rng::seed(0);
    let mut out = Batch::default();
    assert_eq!(t.sample(3, &mut rng, &mut out).unwrap().keys, vec![0, 1, 2]);
    assert_eq!(t.times_sampled(0), Some(1));
    // The next batch starts at the oldest again; 0..2 reach their limit within it.
    assert_eq!(
        t.sample(5, &mut rng, &mut out).unwrap().keys,
        vec![0, 1, 2, 3, 3]
    );
    assert!(t.is_empty());
}

#[test]
fn max_times_sampled_removes_items() {
    for kind in [SamplerKind::Uniform, SamplerKind::prioritized_default()] {
        let mut t = Table::with_sampler("m", SPEC, 100, kind, Some(3)).unwrap();
        t.insert(&batch(0, 50)).unwrap();
        assert_eq!(t.draws_left(), 150);
        let mut rng = Rng::seed(4);
        let mut out = Batch::default();
        let mut seen = vec![0u32; 50];
        for _ in 0..15 {
            let info = t.sample(10, &mut rng, &mut out).unwrap();
            for k in info.keys {
                seen[k as usize] += 1;
            }
        }
        assert!(seen.iter().all(|&c| c == 3), "{kind:?}: {seen:?}");
        assert!(t.is_empty());
        assert!(t.contents().is_empty());
        assert!(t.sample(1, &mut rng, &mut out).is_err());
        assert_eq!(t.sampled(), 150);
        // After removals the ring takes new transitions again.
        t.insert(&batch(50, 100)).unwrap();
        assert_eq!(t.len(), 100);
        assert_eq!(t.oldest_key(), Some(50));
    }
}

#[test]
fn limited_sample_waits_for_min_size_then_succeeds() {
    let table = Table::new("r", SPEC, 1000);
    let lt = Arc::new(LimitedTable::new(table, RateLimiterConfig::min_size(100)).unwrap());
    lt.insert(&batch(0, 10), None).unwrap();
    let sampler = {
        let lt = Arc::clone(&lt);
        thread::spawn(move || {
            let start = Instant::now();
            let mut out = Batch::default();
            let r = lt.sample(32, &mut Rng::seed(1), &mut out, in_secs(10));
            (r, out, start.elapsed())
        })
    };
    thread::sleep(Duration::from_millis(50));
    assert_eq!(lt.info().sampled, 0, "sampler must still be blocked");
    lt.insert(&batch(10, 90), None).unwrap();
    let (r, out, waited) = sampler.join().unwrap();
    let info = r.unwrap();
    assert_eq!(out.len(), 32);
    assert!(info.keys.iter().all(|&k| k < 100));
    assert!(waited >= Duration::from_millis(40), "{waited:?}");
    assert!(waited < Duration::from_secs(5), "{waited:?}");
    let i = lt.info();
    assert_eq!((i.size, i.inserted, i.sampled), (100, 100, 32));
    assert_eq!(i.waits.sample_waits, 1);
    assert_eq!(i.waits.sample_timeouts, 0);
}

#[test]
fn blocked_sample_honours_its_deadline() {
    let lt =
        LimitedTable::new(Table::new("r", SPEC, 100), RateLimiterConfig::min_size(10)).unwrap();
    lt.insert(&batch(0, 3), None).unwrap();
    let start = Instant::now();
    let r = lt.sample(
        1,
        &mut Rng::seed(0),
        &mut Batch::default(),
        Some(start + Duration::from_millis(50)),
    );
    let waited = start.elapsed();
    assert!(waited >= Duration::from_millis(50), "{waited:?}");
    assert!(waited < Duration::from_secs(1), "{waited:?}");
    let e = r.unwrap_err();
    match &e {
        LimitError::DeadlineExceeded { op, n, reason, .. } => {
            assert_eq!((*op, *n), ("sample", 1));
            assert_eq!(
                *reason,
                Blocked::MinSize {
                    size: 3,
                    min_size: 10
                }
            );
        }
        other => panic!("expected DeadlineExceeded, got {other:?}"),
    }
    let msg = e.to_string();
    assert!(
        msg.contains("minimum size") && msg.contains("holds 3"),
        "{msg}"
    );
    assert_eq!(lt.info().waits.sample_timeouts, 1);
    // An insert blocked on the ratio reports that instead.
    lt.set_limits(RateLimiterConfig::sample_to_insert_ratio(1.0, 1, 1.0).unwrap())
        .unwrap();
    let e = lt
        .insert(
            &batch(3, 1),
            Some(Instant::now() + Duration::from_millis(20)),
        )
        .unwrap_err();
    assert!(
        matches!(
            e,
            LimitError::DeadlineExceeded {
                reason: Blocked::InsertRatio { .. },
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("samples-per-insert"), "{e}");
    // A deadline already past does not fail a call that can go ahead.
    lt.set_limits(RateLimiterConfig::min_size(1)).unwrap();
    let past = Some(Instant::now() - Duration::from_millis(1));
    assert!(lt
        .sample(4, &mut Rng::seed(0), &mut Batch::default(), past)
        .is_ok());
}

#[test]
fn set_limits_wakes_a_blocked_sampler() {
    let lt = Arc::new(
        LimitedTable::new(Table::new("r", SPEC, 100), RateLimiterConfig::min_size(50)).unwrap(),
    );
    lt.insert(&batch(0, 10), None).unwrap();
    let sampler = {
        let lt = Arc::clone(&lt);
        thread::spawn(move || {
            let start = Instant::now();
            let r = lt.sample(8, &mut Rng::seed(1), &mut Batch::default(), in_secs(20));
            (r.map(|i| i.keys.len()), start.elapsed())
        })
    };
    thread::sleep(Duration::from_millis(30));
    assert!(lt.set_limits(RateLimiterConfig::min_size(0)).is_err());
    lt.set_limits(RateLimiterConfig::min_size(5)).unwrap();
    let (r, waited) = sampler.join().unwrap();
    assert_eq!(r, Ok(8));
    assert!(waited < Duration::from_secs(5), "{waited:?}");
    assert_eq!(lt.limits(), RateLimiterConfig::min_size(5));
}

#[test]
fn close_wakes_blocked_inserts_and_samples() {
    // A queue whose sampler asks for more than the ratio lets in: the documented stall, with an
    // insert and a sample blocked at once, and no deadlines.
    let table = Table::with_sampler("q", SPEC, 100, SamplerKind::Fifo, Some(1)).unwrap();
    let config = RateLimiterConfig::sample_to_insert_ratio(1.0, 1, 1.0).unwrap();
    let lt = Arc::new(LimitedTable::new(table, config).unwrap());
    // Free while under min size: diff 2.
    lt.insert(&batch(0, 2), None).unwrap();
    let sampler = {
        let lt = Arc::clone(&lt);
        thread::spawn(move || lt.sample(5, &mut Rng::seed(1), &mut Batch::default(), None))
    };
    let inserter = {
        let lt = Arc::clone(&lt);
        thread::spawn(move || lt.insert(&batch(2, 1), None))
    };
    let start = Instant::now();
    while {
        let w = lt.info().waits;
        w.insert_waits == 0 || w.sample_waits == 0
    } {
        assert!(start.elapsed() < Duration::from_secs(5), "never blocked");
        thread::sleep(Duration::from_millis(2));
    }
    let start = Instant::now();
    lt.close();
    assert_eq!(inserter.join().unwrap(), Err(LimitError::Closed));
    assert_eq!(sampler.join().unwrap(), Err(LimitError::Closed));
    assert!(start.elapsed() < Duration::from_secs(1));
    assert!(lt.is_closed());
    assert_eq!(
        lt.sample(1, &mut Rng::seed(0), &mut Batch::default(), None),
        Err(LimitError::Closed)
    );
    // Snapshots still work after close.
    assert_eq!(lt.with_table(|t| t.contents().len()), 2);
}

#[test]
fn close_wakes_a_sampler_that_would_wait_forever() {
    let lt = Arc::new(
        LimitedTable::new(Table::new("r", SPEC, 10), RateLimiterConfig::min_size(5)).unwrap(),
    );
    let sampler = {
        let lt = Arc::clone(&lt);
        thread::spawn(move || {
            let start = Instant::now();
            let r = lt.sample(1, &mut Rng::seed(1), &mut Batch::default(), None);
            (r, start.elapsed())
        })
    };
    thread::sleep(Duration::from_millis(30));
    lt.close();
    let (r, waited) = sampler.join().unwrap();
    assert_eq!(r, Err(LimitError::Closed));
    assert!(waited < Duration::from_secs(1));
}

#[test]
fn samples_per_insert_ratio_holds_between_threads() {
    let (spi, min_size, e) = (4.0, 64, 100.0);
    let config = RateLimiterConfig::sample_to_insert_ratio(spi, min_size, e).unwrap();
    let (n_insert, n_sample) = (8usize, 32usize);
    let lt = Arc::new(LimitedTable::new(Table::new("r", SPEC, 100_000), config).unwrap());
    let total_inserts = 4000u64;
    let producer = {
        let lt = Arc::clone(&lt);
        thread::spawn(move || {
            let mut worst: f64 = f64::NEG_INFINITY;
            for i in 0..total_inserts / n_insert as u64 {
                lt.insert(&batch(i * n_insert as u64, n_insert), in_secs(10))
                    .unwrap();
                worst = worst.max(lt.info().diff.unwrap());
            }
            worst
        })
    };
    let consumer = {
        let lt = Arc::clone(&lt);
        thread::spawn(move || {
            let mut rng = Rng::seed(3);
            let mut out = Batch::default();
            let mut lowest: f64 = f64::INFINITY;
            // Sample until the diff is back at the window's centre, spi × min_size.
            let target = (total_inserts as f64 * spi - spi * min_size as f64) as u64;
            let mut sampled = 0;
            while sampled + n_sample as u64 <= target {
                lt.sample(n_sample, &mut rng, &mut out, in_secs(10))
                    .unwrap();
                sampled += n_sample as u64;
                lowest = lowest.min(lt.info().diff.unwrap());
            }
            lowest
        })
    };
    let highest = producer.join().unwrap();
    let lowest = consumer.join().unwrap();
    let info = lt.info();
    // The diff stays within the window, give or take one batch (the first-item rule).
    assert!(
        highest <= config.max_diff + (n_insert - 1) as f64 * spi,
        "highest {highest}, {config:?}"
    );
    assert!(
        lowest >= config.min_diff - (n_sample - 1) as f64,
        "lowest {lowest}, {config:?}"
    );
    let diff = info.diff.unwrap();
    assert!(
        diff >= config.min_diff - (n_sample - 1) as f64
            && diff <= config.max_diff + (n_insert - 1) as f64 * spi,
        "final diff {diff}"
    );
    let ratio = info.sampled as f64 / info.inserted as f64;
    let slack = config.max_diff + (n_insert - 1) as f64 * spi;
    assert!(
        (ratio - spi).abs() <= slack / info.inserted as f64,
        "ratio {ratio}"
    );
    assert_eq!(info.waits.insert_timeouts + info.waits.sample_timeouts, 0);
}

#[test]
fn batches_larger_than_the_window_do_not_deadlock() {
    // Window of width 2 (spi 1, error buffer 1) with batches of 500 on both sides.
    let config = RateLimiterConfig::sample_to_insert_ratio(1.0, 10, 1.0).unwrap();
    let lt = Arc::new(LimitedTable::new(Table::new("r", SPEC, 10_000), config).unwrap());
    let producer = {
        let lt = Arc::clone(&lt);
        thread::spawn(move || {
            for i in 0..10 {
                lt.insert(&batch(i * 500, 500), in_secs(10)).unwrap();
            }
        })
    };
    let mut rng = Rng::seed(0);
    let mut out = Batch::default();
    for _ in 0..9 {
        lt.sample(500, &mut rng, &mut out, in_secs(10)).unwrap();
    }
    producer.join().unwrap();
    let info = lt.info();
    assert_eq!((info.inserted, info.sampled), (5000, 4500));
}

#[test]
fn limited_queue_hands_each_transition_out_once() {
    let table = Table::with_sampler("q", SPEC, 64, SamplerKind::Fifo, Some(1)).unwrap();
    let lt = Arc::new(LimitedTable::new(table, RateLimiterConfig::min_size(1)).unwrap());
    let producer = {
        let lt = Arc::clone(&lt);
        thread::spawn(move || {
            for i in 0..100 {
                lt.insert(&batch(i * 10, 10), in_secs(10)).unwrap();
            }
        })
    };
    let mut rng = Rng::seed(0);
    let mut out = Batch::default();
    let mut got = Vec::new();
    while got.last() != Some(&999) {
        // Waits while nothing is left to read.
        let info = lt.sample(1, &mut rng, &mut out, in_secs(10)).unwrap();
        got.extend(info.keys);
    }
    producer.join().unwrap();
    // Overwritten-before-read ones are lost (capacity 64), the rest arrive once, in order.
    assert!(got.windows(2).all(|w| w[0] < w[1]), "not in order");
    assert_eq!(*got.last().unwrap(), 999);
    // A sample more than the whole capacity could ever serve fails at once.
    assert!(matches!(
        lt.sample(65, &mut rng, &mut out, None),
        Err(LimitError::Table(TableError::BatchTooLarge { .. }))
    ));
}

#[test]
fn restoring_counters_restores_the_limiter_state() {
    let config = RateLimiterConfig::sample_to_insert_ratio(2.0, 10, 8.0).unwrap();
    let lt = LimitedTable::new(Table::new("r", SPEC, 1000), config).unwrap();
    lt.insert(&batch(0, 20), None).unwrap();
    lt.sample(16, &mut Rng::seed(0), &mut Batch::default(), None)
        .unwrap();
    let before = lt.info();
    let (contents, inserted, sampled) =
        lt.with_table(|t| (t.contents(), t.inserted(), t.sampled()));
    let restored = LimitedTable::new(Table::new("r", SPEC, 1000), config).unwrap();
    restored.with_table(|t| {
        t.insert(&contents).unwrap();
        t.set_counters(inserted, sampled);
    });
    let after = restored.info();
    assert_eq!(after.diff, before.diff);
    assert_eq!(
        (after.size, after.inserted, after.sampled),
        (before.size, before.inserted, before.sampled)
    );
    // Diff 24 = 20·2 − 16, max_diff 28: an insert of one (diff 26) goes, then 28, then blocks.
    restored.insert(&batch(20, 1), None).unwrap();
    restored.insert(&batch(21, 1), None).unwrap();
    let soon = Some(Instant::now() + Duration::from_millis(10));
    assert!(matches!(
        restored.insert(&batch(22, 1), soon),
        Err(LimitError::DeadlineExceeded { .. })
    ));
}

#[test]
fn bad_requests_fail_without_waiting() {
    let lt =
        LimitedTable::new(Table::new("r", SPEC, 10), RateLimiterConfig::min_size(1000)).unwrap();
    let mut wrong = batch(0, 2);
    wrong.reward[0] = f32::NAN;
    let start = Instant::now();
    assert!(matches!(
        lt.insert(&wrong, None),
        Err(LimitError::Table(TableError::Invalid(_)))
    ));
    let other = Batch::with_capacity(
        BatchSpec {
            obs_dim: 2,
            act_dim: 1,
        },
        0,
    );
    assert!(matches!(
        lt.insert(&other, None),
        Err(LimitError::Table(TableError::Dims { .. }))
    ));
    assert!(matches!(
        lt.sample(usize::MAX, &mut Rng::seed(0), &mut Batch::default(), None),
        Err(LimitError::Table(TableError::BatchTooLarge { .. }))
    ));
    assert!(start.elapsed() < Duration::from_secs(1));
}

/// Transitions per second (millions) of the best of `reps` timed runs of `f`, each moving
/// `per_run` transitions: the best run is the one least disturbed by other work on the machine.
fn best_rate(reps: usize, per_run: usize, mut f: impl FnMut()) -> f64 {
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            per_run as f64 / t.elapsed().as_secs_f64() / 1e6
        })
        .fold(0.0, f64::max)
}

/// Pendulum-sized transitions: obs 3, action 1, batches of 256, a 1M-capacity table.
#[test]
#[ignore = "throughput measurement; run with --ignored --nocapture"]
fn throughput() {
    const CAP: usize = 1_000_000;
    const B: usize = 256;
    const ROUNDS: usize = CAP / B;
    const REPS: usize = 5;
    let src = batch(0, B);
    let mut rng = Rng::seed(0);
    let mut out = Batch::default();
    let mut info = Default::default();

    println!(
        "transitions/s (millions), best of {REPS} runs of {} transitions",
        ROUNDS * B
    );
    for (name, kind, limit) in [
        ("uniform", SamplerKind::Uniform, None),
        ("prioritized", SamplerKind::prioritized_default(), None),
        ("fifo", SamplerKind::Fifo, None),
        ("uniform, max_times 1000", SamplerKind::Uniform, Some(1000)),
        (
            "prioritized, max_times 1000",
            SamplerKind::prioritized_default(),
            Some(1000),
        ),
    ] {
        let mut t = Table::with_sampler("bench", SPEC, CAP, kind, limit).unwrap();
        // Fill once (page faults), then time inserts into a full ring (evicting).
        for _ in 0..ROUNDS + 1 {
            t.insert(&src).unwrap();
        }
        let ins = best_rate(REPS, ROUNDS * B, || {
            for _ in 0..ROUNDS {
                t.insert(&src).unwrap();
            }
        });
        let smp = best_rate(REPS, ROUNDS * B, || {
            for _ in 0..ROUNDS {
                t.sample_into(B, &mut rng, &mut out, &mut info).unwrap();
            }
        });
        let mut line = format!("{name:>28}: insert {ins:6.2}, sample {smp:6.2}");
        if matches!(kind, SamplerKind::Prioritized { .. }) {
            let prios: Vec<f64> = (0..B).map(|i| 0.1 + i as f64 * 0.01).collect();
            let upd = best_rate(REPS, ROUNDS * B, || {
                for _ in 0..ROUNDS {
                    t.sample_into(B, &mut rng, &mut out, &mut info).unwrap();
                    t.update_priorities(&info.keys, &prios).unwrap();
                }
            });
            line += &format!(", sample + update_priorities {upd:6.2}");
        }
        println!("{line}");
    }

    // Through the limiter (one thread, uncontended lock).
    let lt = LimitedTable::new(
        Table::new("bench", SPEC, CAP),
        RateLimiterConfig::sample_to_insert_ratio(1.0, 1000, 1e12).unwrap(),
    )
    .unwrap();
    for _ in 0..ROUNDS + 1 {
        lt.insert(&src, None).unwrap();
    }
    let ins = best_rate(REPS, ROUNDS * B, || {
        for _ in 0..ROUNDS {
            lt.insert(&src, None).unwrap();
        }
    });
    let smp = best_rate(REPS, ROUNDS * B, || {
        for _ in 0..ROUNDS {
            lt.sample(B, &mut rng, &mut out, None).unwrap();
        }
    });
    println!(
        "{:>28}: insert {ins:6.2}, sample {smp:6.2}",
        "LimitedTable, uniform"
    );
}
