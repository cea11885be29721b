//! Replay, learner and two actors as separate processes on shared memory: the learner's weight
//! broadcasts reach the actors (their transitions carry policy versions > 0), and the replay's
//! samples-per-insert limiter holds updates per env step at 1, however the actors are scheduled.

mod common;

use maxent_proto::client::ReplayClient;
use std::process::{Child, Stdio};
use std::time::Duration;

struct Procs(Vec<Child>);

impl Drop for Procs {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

#[test]
fn learner_and_actors_share_weights_and_the_update_ratio_holds() {
    let dir = common::TempDir::new("cluster");
    let id = std::process::id();
    let (replay_name, weights_name) = (
        format!("t-cluster-replay-{id}"),
        format!("t-cluster-w-{id}"),
    );
    let replay_url = format!("shm://{replay_name}");
    let port = common::free_port();
    let mut procs = Procs(Vec::new());
    procs.0.push(
        common::maxent()
            .args([
                "replay",
                "--listen",
                &format!("127.0.0.1:{port}"),
                "--shm",
                &replay_name,
            ])
            .args([
                "--min-size",
                "256",
                "--samples-per-insert",
                "256",
                "--data-dir",
            ])
            .arg(dir.path().join("replay"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let url = format!("http://127.0.0.1:{port}");
    common::wait_replay(&url);
    let mut c = ReplayClient::connect(&url).unwrap();
    let updates = 1200u64;
    let learner = common::maxent()
        .args([
            "learner",
            "--replay",
            &replay_url,
            "--weights",
            &weights_name,
            "--json",
        ])
        .args([
            "--updates",
            &updates.to_string(),
            "--publish-every",
            "20",
            "--eval-episodes",
            "1",
        ])
        .arg("--out")
        .arg(dir.path().join("learner"))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    for i in 0..2 {
        procs.0.push(
            common::maxent()
                .args(["actor", "--replay", &replay_url, "--weights", &weights_name])
                .args(["--actor-id", &i.to_string(), "--ship-every", "1"])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        );
    }
    let out = learner.wait_with_output().unwrap();
    assert!(out.status.success(), "learner failed");
    let summary: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap()).unwrap();
    assert_eq!(summary["updates"], updates);

    // Stop the actors, then look at what replay holds.
    for c in procs.0.iter_mut().skip(1) {
        let _ = c.kill();
        let _ = c.wait();
    }
    let t = c.info(Duration::from_secs(2)).unwrap().tables.remove(0);
    // One update of 256 samples per inserted transition past the first 256, within the
    // limiter's error buffer (10 × 256 samples = 10 transitions) and the actors' last steps.
    let per_step = (t.sampled as f64 / 256.0) / (t.inserted as f64 - 256.0);
    assert!(
        (0.9..=1.1).contains(&per_step),
        "updates per env step {per_step} ({t:?})"
    );
    let s = c.sample("replay", 1024, Duration::from_secs(2)).unwrap();
    let newest = s.batch.policy_version.iter().max().copied().unwrap_or(0);
    assert!(
        newest > 0,
        "no transition was collected with broadcast weights"
    );
    let actors: std::collections::HashSet<u32> = s.batch.actor_id.iter().copied().collect();
    assert_eq!(actors.len(), 2, "both actors contributed");
}

/// `maxent up` starts the processes, trains to the step budget and ends with the same summary
/// keys as `maxent train`; a budget below learning_starts is refused.
#[test]
fn up_runs_a_short_cluster_and_summarises() {
    let dir = common::TempDir::new("up");
    let out = dir.path().join("run");
    let o = common::run(
        &[
            "up",
            "--env",
            "Pendulum-v1",
            "--actors",
            "2",
            "--steps",
            "700",
            "--json",
            "--out",
            out.to_str().unwrap(),
        ],
        "",
    );
    assert!(o.status.success(), "up failed: {}", common::stderr(&o));
    let s = common::stdout_lines(&o).pop().unwrap();
    for key in [
        "env",
        "steps",
        "seed",
        "eval_return_mean",
        "eval_return_std",
        "updates_per_s",
        "wall_s",
    ] {
        assert!(!s[key].is_null(), "summary lacks {key}: {s}");
    }
    assert_eq!(s["updates"], 600);
    assert!(s["steps"].as_u64().unwrap() >= 700, "{s}");
    assert!(out.join("learner").join("checkpoint.safetensors").exists());

    let o = common::run(&["up", "--steps", "50"], "");
    assert!(!o.status.success());
    assert!(
        common::stderr(&o).contains("learning_starts"),
        "{}",
        common::stderr(&o)
    );
}
