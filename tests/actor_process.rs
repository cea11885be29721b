//! `maxent actor` against a real replay process: the replay service is SIGKILLed and restarted
//! while the actor runs; the actor buffers and retries, and every transition it stepped arrives
//! (at least once).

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

fn start_replay(port: u16, dir: &std::path::Path, shm: Option<&str>) -> std::process::Child {
    let mut cmd = common::maxent();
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
    let mut replay = Guard(start_replay(port, dir.path(), shm));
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
    // Kill replay once the actor has shipped some, keep it down for a while, restart it.
    let mut c = ReplayClient::connect(&url).unwrap();
    let t0 = Instant::now();
    loop {
        let n = c
            .info(Duration::from_secs(1))
            .map(|i| i.tables[0].inserted)
            .unwrap_or(0);
        if n >= 3_000 {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "actor shipped nothing"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    replay.0.kill().unwrap();
    replay.0.wait().unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    let _replay = Guard(start_replay(port, dir.path(), shm));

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

    let mut c = ReplayClient::connect(&url).unwrap();
    let info = c.info(Duration::from_secs(2)).unwrap();
    // Every stepped transition arrived. Delivery is at least once: a batch that was durable
    // when the server died, before its ack reached the actor, is sent again (one batch of 30).
    let inserted = info.tables[0].inserted;
    assert!(
        (steps..=steps + 30).contains(&inserted),
        "inserted {inserted} for {steps} steps"
    );
    let s = c.sample("replay", 64, Duration::from_secs(2)).unwrap();
    assert!(s.batch.actor_id.iter().all(|&a| a == 5));
}
