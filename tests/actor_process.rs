//! `maxent actor` against a real replay process: the replay service dies and is restarted while
//! the actor runs; the actor buffers and retries, and every transition it stepped arrives
//! exactly once — also the batch that was durable when the service died, before its ack left.

mod common;

use maxent_proto::client::ReplayClient;
use std::process::Stdio;
use std::time::{Duration, Instant};

/// Kills the child when dropped, so a failed assertion leaves no process behind.
struct Guard(std::process::Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A replay process; with `abort_after = Some(n)` it aborts right after its n-th insert is
/// durable, before acknowledging it (`MAXENT_FAULT_ABORT_AFTER_DURABLE`).
fn start_replay(
    port: u16,
    dir: &std::path::Path,
    shm: Option<&str>,
    abort_after: Option<u64>,
) -> std::process::Child {
    let mut cmd = common::maxent();
    if let Some(n) = abort_after {
        cmd.env("MAXENT_FAULT_ABORT_AFTER_DURABLE", n.to_string());
    }
    cmd.args(["replay", "--listen", &format!("127.0.0.1:{port}")]);
    if let Some(name) = shm {
        cmd.args(["--shm", name]);
    }
    let child = cmd
        .arg("--data-dir")
        .arg(dir)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    common::wait_replay(&format!("http://127.0.0.1:{port}"));
    child
}

#[test]
fn actor_loses_nothing_while_replay_restarts_grpc() {
    actor_loses_nothing_while_replay_restarts(false);
}

#[test]
fn actor_loses_nothing_while_replay_restarts_shm() {
    actor_loses_nothing_while_replay_restarts(true);
}

fn actor_loses_nothing_while_replay_restarts(over_shm: bool) {
    let tag = if over_shm { "shm" } else { "grpc" };
    let dir = common::TempDir::new(&format!("actor-replay-{tag}"));
    let port = common::free_port();
    let url = format!("http://127.0.0.1:{port}");
    let shm = format!("t-actor-replay-{}", std::process::id());
    let shm = over_shm.then_some(shm.as_str());
    let actor_url = shm.map_or(url.clone(), |n| format!("shm://{n}"));
    // 100 batches of 30 are durable and acknowledged, the 101st durable but not acknowledged.
    let mut replay = Guard(start_replay(port, dir.path(), shm, Some(101)));
    let steps = 30_000u64;
    let actor = common::maxent()
        .args([
            "actor",
            "--replay",
            &actor_url,
            "--env",
            "Pendulum-v1",
            "--envs",
            "3",
            "--actor-id",
            "5",
        ])
        .args(["--steps", &steps.to_string(), "--ship-every", "30"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let died = loop {
        if let Some(status) = replay.0.try_wait().unwrap() {
            break status;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "replay never reached its fault"
        );
        std::thread::sleep(Duration::from_millis(10));
    };
    assert!(!died.success(), "replay exited cleanly instead of aborting");
    std::thread::sleep(Duration::from_millis(1500));
    let _replay = Guard(start_replay(port, dir.path(), shm, None));

    let out = actor.wait_with_output().unwrap();
    assert!(out.status.success(), "actor failed");
    let summary: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap()).unwrap();
    assert_eq!(summary["env_steps"], steps);
    assert_eq!(summary["acked"], steps);
    assert!(
        summary["insert_failures"].as_u64().unwrap() > 0,
        "the outage was not noticed: {summary}"
    );
    // The unacknowledged batch was resent and recognised from the log (it was durable).
    assert!(
        summary["duplicates"].as_u64().unwrap() >= 1,
        "no resend was recognised: {summary}"
    );
    assert!(summary["producer"]
        .as_str()
        .is_some_and(|p| p.ends_with("/actor-5")));

    let mut c = ReplayClient::connect(&url).unwrap();
    let info = c.info(Duration::from_secs(2)).unwrap();
    // Exactly once: the table holds exactly the env steps taken (at least once held one more
    // batch of 30 here).
    assert_eq!(info.tables[0].inserted, steps, "{info:?}");
    assert_eq!(info.tables[0].size, steps, "{info:?}");
    let s = c.sample("replay", 64, Duration::from_secs(2)).unwrap();
    assert!(s.batch.actor_id.iter().all(|&a| a == 5));
}

/// Without a producer id (`--producer-id none`) delivery is at least once: the same crash
/// stores the unacknowledged batch twice. This is what the tag prevents.
#[test]
fn untagged_actor_stores_the_unacknowledged_batch_twice() {
    let dir = common::TempDir::new("actor-replay-untagged");
    let port = common::free_port();
    let url = format!("http://127.0.0.1:{port}");
    let mut replay = Guard(start_replay(port, dir.path(), None, Some(20)));
    let steps = 3_000u64;
    let actor = common::maxent()
        .args(["actor", "--replay", &url, "--env", "Pendulum-v1"])
        .args(["--steps", &steps.to_string(), "--ship-every", "30"])
        .args(["--producer-id", "none"])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while replay.0.try_wait().unwrap().is_none() {
        assert!(t0.elapsed() < Duration::from_secs(120), "no fault");
        std::thread::sleep(Duration::from_millis(10));
    }
    let _replay = Guard(start_replay(port, dir.path(), None, None));
    let out = actor.wait_with_output().unwrap();
    assert!(out.status.success(), "actor failed");
    let mut c = ReplayClient::connect(&url).unwrap();
    let info = c.info(Duration::from_secs(2)).unwrap();
    assert_eq!(info.tables[0].inserted, steps + 30, "{info:?}");
}

/// A restarted actor (`--incarnation 1`, as `maxent up` passes after a restart) does not step
/// its predecessor's episodes again: other env resets and random actions, episode ids from
/// 2^32. The same incarnation repeats itself exactly (the seeded start stays reproducible).
#[test]
fn a_restarted_actor_draws_new_streams() {
    let dir = common::TempDir::new("actor-incarnation");
    let port = common::free_port();
    let url = format!("http://127.0.0.1:{port}");
    let _replay = Guard(start_replay(port, dir.path(), None, None));
    let run = |incarnation: &str| {
        let o = common::maxent()
            .args([
                "actor",
                "--replay",
                &url,
                "--env",
                "Pendulum-v1",
                "--seed",
                "3",
            ])
            .args([
                "--steps",
                "40",
                "--ship-every",
                "40",
                "--incarnation",
                incarnation,
            ])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", common::stderr(&o));
    };
    let mut c = ReplayClient::connect(&url).unwrap();
    let mut contents = Vec::new();
    for inc in ["0", "0", "1"] {
        run(inc);
        let info = c.info(Duration::from_secs(2)).unwrap();
        contents.push(info.tables[0].inserted);
    }
    assert_eq!(contents, vec![40, 80, 120]);
    // All 120 held: group by the first observation and episode id.
    let s = c.sample("replay", 4096, Duration::from_secs(2)).unwrap();
    let mut rows = std::collections::HashMap::<(u32, u32, u64), usize>::new();
    for k in 0..s.batch.len() {
        let o = &s.batch.obs[k * 3..k * 3 + 3];
        *rows
            .entry((o[0].to_bits(), o[2].to_bits(), s.batch.episode_id[k]))
            .or_default() += 1;
    }
    let twice = rows.keys().filter(|k| k.2 < 1 << 32).count();
    let restarted = rows.keys().filter(|k| k.2 >= 1 << 32).count();
    // Incarnation 0 twice: the same 40 rows (each seen); incarnation 1: 40 new ones.
    assert_eq!(twice, 40, "incarnation 0 did not repeat itself");
    assert_eq!(restarted, 40, "incarnation 1 repeated incarnation 0's rows");
    let first: std::collections::HashSet<_> = rows
        .keys()
        .filter(|k| k.2 < 1 << 32)
        .map(|k| (k.0, k.1))
        .collect();
    let same = rows
        .keys()
        .filter(|k| k.2 >= 1 << 32 && first.contains(&(k.0, k.1)))
        .count();
    assert_eq!(
        same, 0,
        "incarnation 1 stepped incarnation 0's states again"
    );
}
