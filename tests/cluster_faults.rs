//! Fault tolerance of `maxent up` with real processes. One short Pendulum-v1 run in which an
//! actor, then the learner, then the replay service are SIGKILLed: `up` restarts each; the
//! learner resumes from its checkpoint (its update counter goes on from there, not from zero);
//! replay restarts from its log with the data it had; and the run still learns.

mod common;

use common::{pid, procs, Guard};

use maxent_proto::client::ReplayClient;
use serde_json::Value;
use std::path::Path;
use std::process::Stdio;
use std::time::{Duration, Instant};

fn sigkill(pid: u32) {
    let ok = std::process::Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill -KILL {pid}");
}

/// Polls `f` every 50 ms until it returns Some, failing after `limit`.
fn wait_for<T>(what: &str, limit: Duration, mut f: impl FnMut() -> Option<T>) -> T {
    let t0 = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        assert!(t0.elapsed() < limit, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn learner_records(dir: &Path) -> Vec<Value> {
    std::fs::read_to_string(dir.join("learner").join("metrics.jsonl"))
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect()
}

#[test]
fn up_survives_sigkill_of_actor_learner_and_replay() {
    let tmp = common::TempDir::new("faults");
    let dir = tmp.path().join("run");
    // 8000 steps (see the bar at the end).
    let steps = 8000u64;
    let up = Guard(
        common::maxent()
            .args(["up", "--env", "Pendulum-v1", "--actors", "2"])
            .args([
                "--steps",
                &steps.to_string(),
                "--seed",
                "0",
                "--json",
                "--out",
            ])
            .arg(&dir)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let limit = Duration::from_secs(120);
    let url = wait_for("procs.json", limit, || {
        procs(&dir).and_then(|p| p["replay"].as_str().map(String::from))
    });
    let mut c = ReplayClient::connect(&url).unwrap();
    let table = |c: &mut ReplayClient| {
        c.info(Duration::from_secs(1))
            .ok()
            .map(|mut i| i.tables.remove(0))
    };

    // 1. An actor.
    wait_for("1500 env steps", limit, || {
        table(&mut c).filter(|t| t.inserted >= 1500)
    });
    let actor = pid(&dir, "actor0").unwrap();
    sigkill(actor);
    wait_for("actor0 restarted", limit, || {
        pid(&dir, "actor0").filter(|&p| p != actor)
    });

    // 2. The learner, once it has checkpointed (every 1000 updates) and gone on past it.
    let sampled_at_kill = wait_for("2300 updates", limit, || {
        table(&mut c)
            .map(|t| t.sampled / 256)
            .filter(|&u| u >= 2300)
    });
    let learner = pid(&dir, "learner").unwrap();
    sigkill(learner);
    let logged = learner_records(&dir)
        .iter()
        .filter(|r| r["kind"] == "learner")
        .filter_map(|r| r["updates"].as_u64())
        .max()
        .unwrap();
    let resume = wait_for("the learner's resume record", limit, || {
        learner_records(&dir)
            .into_iter()
            .find(|r| r["kind"] == "resume")
    });
    let resumed_at = resume["updates"].as_u64().unwrap();
    // It resumed from its last checkpoint: at or after the last multiple of 1000 it had
    // logged, and no later than the batches it had been given.
    assert!(
        resumed_at >= logged / 1000 * 1000 && resumed_at >= 2000,
        "resumed at {resumed_at}; it had logged {logged} updates"
    );
    assert!(
        resumed_at <= sampled_at_kill + 2,
        "{resumed_at} > {sampled_at_kill}"
    );

    // 3. Replay: it comes back with what it held.
    let before = wait_for("4000 env steps", limit, || {
        table(&mut c).filter(|t| t.inserted >= 4000)
    });
    let replay = pid(&dir, "replay").unwrap();
    sigkill(replay);
    wait_for("replay restarted", limit, || {
        pid(&dir, "replay").filter(|&p| p != replay)
    });
    let after = wait_for("replay answering", limit, || table(&mut c));
    assert!(
        after.size >= before.size && after.inserted >= before.inserted,
        "replay lost data across its restart: before {before:?}, after {after:?}"
    );

    // The run finishes and still learns.
    let mut up = up;
    let status = wait_for("up to finish", Duration::from_secs(400), || {
        up.0.try_wait().unwrap()
    });
    let mut out = String::new();
    std::io::Read::read_to_string(&mut up.0.stdout.take().unwrap(), &mut out).unwrap();
    assert!(status.success(), "up failed: {out}");
    let s: Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    // One update per env step past the preset's learning_starts (100 for Pendulum-v1).
    assert_eq!(s["updates"], steps - 100, "{s}");
    assert!(s["actor_restarts"].as_u64().unwrap() >= 1, "{s}");
    assert_eq!(s["learner_restarts"], 1, "{s}");
    assert_eq!(s["replay_restarts"], 1, "{s}");
    assert!(s["steps"].as_u64().unwrap() >= steps, "{s}");
    let ret = s["eval_return_mean"].as_f64().unwrap();
    eprintln!("after the faults: {s}");
    // The run still learns after the faults (uniform random actions score about −1200). This
    // bar missed in about 1 of 8 runs (−337) until actors stopped stepping while replay was
    // away: during its restart each actor stepped thousands of transitions a second with one
    // stale policy (11,552 queued in 2 s in one run), so the run's last few thousand env steps
    // came from the policy of its middle, not from the one being trained.
    assert!(ret >= -300.0, "eval return {ret} after the faults: {s}");
}
