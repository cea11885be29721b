//! Tests of the weight broadcast (`maxent_proto::weights`): content, latest-value delivery to
//! many subscribers, late joiners, timeouts, version order, a killed subscriber, a restarted
//! publisher, and publish→receive latency.

use std::io::BufRead;
use std::sync::{Arc, Barrier};
use std::time::{Duration, Instant};

use maxent_proto::weights::{WeightPublisher, WeightSubscriber, WeightsError};

/// A name unique to this test and process, so parallel runs do not meet.
fn unique(test: &str) -> String {
    format!("test/weights/{}/{test}", std::process::id())
}

/// A blob of `len` bytes for `version` that carries its own check: bytes 0..8 the version,
/// the last 8 bytes a sum over the rest.
fn blob(version: u64, len: usize) -> Vec<u8> {
    let mut b: Vec<u8> = (0..len)
        .map(|i| (i as u64).wrapping_mul(31).wrapping_add(version) as u8)
        .collect();
    b[..8].copy_from_slice(&version.to_le_bytes());
    let sum = inner_sum(&b[..len - 8]);
    b[len - 8..].copy_from_slice(&sum.to_le_bytes());
    b
}

fn inner_sum(b: &[u8]) -> u64 {
    b.iter().enumerate().fold(0u64, |h, (i, &x)| {
        h.wrapping_mul(1_000_003) ^ (x as u64 + i as u64)
    })
}

/// Checks a blob made by [`blob`] and returns its version.
fn check(version: u64, b: &[u8]) -> u64 {
    assert!(b.len() >= 16, "blob too short");
    let mut v = [0u8; 8];
    v.copy_from_slice(&b[..8]);
    let inside = u64::from_le_bytes(v);
    assert_eq!(inside, version, "header version and payload version differ");
    let mut s = [0u8; 8];
    s.copy_from_slice(&b[b.len() - 8..]);
    assert_eq!(
        u64::from_le_bytes(s),
        inner_sum(&b[..b.len() - 8]),
        "torn or garbled blob for version {version}"
    );
    inside
}

#[test]
fn roundtrip_300k() {
    let name = unique("roundtrip");
    let mut publisher = WeightPublisher::bind(&name).unwrap();
    let mut sub = WeightSubscriber::connect(&name).unwrap();
    assert!(sub.latest().unwrap().is_none());
    let sent = blob(1, 300 * 1024);
    publisher.publish(1, &sent).unwrap();
    let (v, got) = sub
        .wait_newer(0, Duration::from_secs(3))
        .unwrap()
        .expect("blob");
    assert_eq!(v, 1);
    assert_eq!(got, sent);
    assert!(sub.latest().unwrap().is_none(), "returned twice");
}

#[test]
fn eight_subscribers_see_final_version_of_burst() {
    const SUBS: usize = 8;
    const N: u64 = 50;
    let name = unique("burst");
    let mut publisher = WeightPublisher::bind(&name).unwrap();
    let barrier = Arc::new(Barrier::new(SUBS + 1));
    let threads: Vec<_> = (0..SUBS)
        .map(|_| {
            let name = name.clone();
            let barrier = Arc::clone(&barrier);
            std::thread::spawn(move || {
                let mut sub = WeightSubscriber::connect(&name).unwrap();
                barrier.wait();
                let deadline = Instant::now() + Duration::from_secs(10);
                let mut last = 0;
                let mut seen = 0;
                while last < N && Instant::now() < deadline {
                    if let Some((v, b)) = sub.wait_newer(last, Duration::from_millis(500)).unwrap()
                    {
                        check(v, &b);
                        assert!(v > last, "version went from {last} to {v}");
                        last = v;
                        seen += 1;
                    }
                }
                (last, seen)
            })
        })
        .collect();
    barrier.wait();
    for v in 1..=N {
        publisher
            .publish(v, &blob(v, 64 * 1024 + v as usize))
            .unwrap();
        if v % 10 == 0 {
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    for t in threads {
        let (last, seen) = t.join().unwrap();
        assert_eq!(last, N, "a subscriber missed the final version");
        assert!(seen >= 1);
    }
}

#[test]
fn late_joiner_gets_latest() {
    let name = unique("late");
    let mut publisher = WeightPublisher::bind(&name).unwrap();
    for v in 1..=5 {
        publisher.publish(v, &blob(v, 20_000)).unwrap();
    }
    let mut sub = WeightSubscriber::connect(&name).unwrap();
    let (v, b) = sub
        .wait_newer(0, Duration::from_secs(3))
        .unwrap()
        .expect("late joiner got nothing");
    assert_eq!(v, 5);
    check(5, &b);
}

#[test]
fn wait_newer_times_out() {
    let name = unique("timeout");
    let mut publisher = WeightPublisher::bind(&name).unwrap();
    let mut sub = WeightSubscriber::connect(&name).unwrap();
    let t = Instant::now();
    assert!(sub
        .wait_newer(0, Duration::from_millis(200))
        .unwrap()
        .is_none());
    let waited = t.elapsed();
    assert!(waited >= Duration::from_millis(200), "{waited:?}");
    assert!(waited < Duration::from_millis(1000), "{waited:?}");
    publisher.publish(3, &blob(3, 1000)).unwrap();
    assert_eq!(
        sub.wait_newer(0, Duration::from_secs(3))
            .unwrap()
            .unwrap()
            .0,
        3
    );
    let t = Instant::now();
    assert!(sub
        .wait_newer(3, Duration::from_millis(150))
        .unwrap()
        .is_none());
    assert!(t.elapsed() >= Duration::from_millis(150));
}

#[test]
fn versions_only_increase() {
    let name = unique("order");
    let mut publisher = WeightPublisher::bind(&name).unwrap();
    publisher.publish(5, b"five-five-five-5").unwrap();
    assert!(matches!(
        publisher.publish(5, b"again"),
        Err(WeightsError::VersionNotIncreasing {
            version: 5,
            last: 5
        })
    ));
    assert!(matches!(
        publisher.publish(4, b"older"),
        Err(WeightsError::VersionNotIncreasing { .. })
    ));
    assert!(matches!(
        publisher.publish(6, &vec![0u8; (16 << 20) + 1]),
        Err(WeightsError::TooLarge { .. })
    ));
    let mut sub = WeightSubscriber::connect(&name).unwrap();
    let mut last = 0;
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut next = 6;
    while last < 20 && Instant::now() < deadline {
        if next <= 20 {
            publisher.publish(next, &blob(next, 4096)).unwrap();
            next += 1;
        }
        if let Some((v, b)) = sub.wait_newer(last, Duration::from_millis(50)).unwrap() {
            check(v, &b);
            assert!(v > last);
            last = v;
        }
    }
    assert_eq!(last, 20);
}

#[test]
fn restarted_publisher_is_seen() {
    let name = unique("restart");
    let mut sub = WeightSubscriber::connect(&name).unwrap();
    {
        let mut publisher = WeightPublisher::bind(&name).unwrap();
        publisher.publish(100, &blob(100, 5000)).unwrap();
        assert_eq!(
            sub.wait_newer(0, Duration::from_secs(3))
                .unwrap()
                .unwrap()
                .0,
            100
        );
    }
    // A new learner that starts its versions over is still newer (later epoch).
    let mut publisher = WeightPublisher::bind(&name).unwrap();
    publisher.publish(1, &blob(1, 5000)).unwrap();
    let (v, b) = sub
        .wait_newer(100, Duration::from_secs(3))
        .unwrap()
        .expect("blob of the restarted publisher");
    assert_eq!(v, 1);
    check(1, &b);
}

/// Body of the child process of `killed_subscriber_does_not_block`: connects, says so, waits
/// to be killed. Ignored in an ordinary run; the parent runs it with `--ignored`.
#[test]
#[ignore = "the body of a child process that another test starts"]
fn child_subscriber_process() {
    let Ok(name) = std::env::var("MAXENT_WEIGHTS_CHILD") else {
        return;
    };
    let mut sub = WeightSubscriber::connect(&name).unwrap();
    // Take one blob into the subscriber's hands, then stop reading.
    let _ = sub.wait_newer(0, Duration::from_secs(5));
    println!("CHILD-READY");
    std::thread::sleep(Duration::from_secs(30));
}

#[test]
fn killed_subscriber_does_not_block() {
    let name = unique("killed");
    let mut publisher = WeightPublisher::bind(&name).unwrap();
    publisher.publish(1, &blob(1, 100_000)).unwrap();
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "child_subscriber_process",
            "--exact",
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("MAXENT_WEIGHTS_CHILD", &name)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let mut ready = false;
    for line in std::io::BufReader::new(stdout).lines() {
        if line.unwrap().contains("CHILD-READY") {
            ready = true;
            break;
        }
    }
    assert!(ready, "child subscriber did not start");
    // SIGKILL: no destructor runs in the child.
    child.kill().unwrap();
    child.wait().unwrap();
    let t = Instant::now();
    for v in 2..=40 {
        publisher.publish(v, &blob(v, 100_000)).unwrap();
    }
    assert!(t.elapsed() < Duration::from_secs(2), "publisher was slowed");
    let mut sub = WeightSubscriber::connect(&name).unwrap();
    let (v, b) = sub
        .wait_newer(0, Duration::from_secs(3))
        .unwrap()
        .expect("new subscriber after the kill got nothing");
    assert_eq!(v, 40);
    check(40, &b);
}

#[test]
fn latency_8_subscribers_270k() {
    const SUBS: usize = 8;
    const ROUNDS: u64 = 150;
    const LEN: usize = 270 * 1024;
    let name = unique("latency");
    let mut publisher = WeightPublisher::bind(&name).unwrap();
    let base = Instant::now();
    let barrier = Arc::new(Barrier::new(SUBS + 1));
    let threads: Vec<_> = (0..SUBS)
        .map(|_| {
            let name = name.clone();
            let barrier = Arc::clone(&barrier);
            std::thread::spawn(move || {
                let mut sub = WeightSubscriber::connect(&name).unwrap();
                barrier.wait();
                let mut lat = Vec::new();
                let mut last = 0;
                let deadline = Instant::now() + Duration::from_secs(10);
                while last < ROUNDS && Instant::now() < deadline {
                    if let Some((v, b)) = sub.wait_newer(last, Duration::from_millis(500)).unwrap()
                    {
                        let now = base.elapsed().as_nanos() as u64;
                        let mut t = [0u8; 8];
                        t.copy_from_slice(&b[8..16]);
                        lat.push(now.saturating_sub(u64::from_le_bytes(t)));
                        last = v;
                    }
                }
                lat
            })
        })
        .collect();
    barrier.wait();
    let mut payload = vec![0u8; LEN];
    for v in 1..=ROUNDS {
        payload[..8].copy_from_slice(&v.to_le_bytes());
        let sent = base.elapsed().as_nanos() as u64;
        payload[8..16].copy_from_slice(&sent.to_le_bytes());
        publisher.publish(v, &payload).unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    let mut all: Vec<u64> = threads
        .into_iter()
        .flat_map(|t| t.join().unwrap())
        .collect();
    all.sort_unstable();
    assert!(!all.is_empty());
    let pct = |p: f64| all[((all.len() - 1) as f64 * p) as usize] as f64 / 1e6;
    println!(
        "weights latency, {SUBS} subscribers, {LEN} B, {} samples: p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms",
        all.len(),
        pct(0.5),
        pct(0.99),
        pct(1.0)
    );
}

/// Body of the child process of `killed_publisher_is_replaced`: binds, publishes version 500,
/// says so, waits to be killed. Ignored in an ordinary run; the parent runs it with `--ignored`.
#[test]
#[ignore = "the body of a child process that another test starts"]
fn child_publisher_process() {
    let Ok(name) = std::env::var("MAXENT_WEIGHTS_CHILD_PUB") else {
        return;
    };
    let mut publisher = WeightPublisher::bind(&name).unwrap();
    publisher.publish(500, &blob(500, 50_000)).unwrap();
    println!("CHILD-READY");
    std::thread::sleep(Duration::from_secs(30));
}

#[test]
fn killed_publisher_is_replaced() {
    let name = unique("killed-pub");
    let mut sub = WeightSubscriber::connect(&name).unwrap();
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "child_publisher_process",
            "--exact",
            "--ignored",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("MAXENT_WEIGHTS_CHILD_PUB", &name)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let ready = std::io::BufReader::new(stdout)
        .lines()
        .any(|l| l.is_ok_and(|l| l.contains("CHILD-READY")));
    assert!(ready, "child publisher did not start");
    let (v, _) = sub
        .wait_newer(0, Duration::from_secs(3))
        .unwrap()
        .expect("blob of the child publisher");
    assert_eq!(v, 500);
    child.kill().unwrap();
    child.wait().unwrap();
    let mut publisher = WeightPublisher::bind(&name).unwrap();
    publisher.publish(1, &blob(1, 50_000)).unwrap();
    let (v, b) = sub
        .wait_newer(500, Duration::from_secs(3))
        .unwrap()
        .expect("blob of the replacement publisher");
    assert_eq!(v, 1);
    check(1, &b);
}
