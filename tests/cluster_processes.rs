//! Replay, learner and two actors as separate processes: the learner's weight broadcasts reach
//! both actors — one over shared memory, one over the learner's gRPC stream — (their
//! transitions carry policy versions > 0), and the replay's samples-per-insert limiter holds
//! updates per env step at 1, however the actors are scheduled. `maxent up` end to end,
//! `maxent status` against it, a Ctrl-C that stops every process and a rerun that continues;
//! and `maxent bench cluster` at its smallest.

mod common;

use maxent_proto::client::ReplayClient;
use std::process::{Child, Stdio};
use std::time::Duration;

struct Procs(Vec<Child>);

/// `maxent actor` inserting into `replay` with weights from `weights`, output discarded.
fn actor(replay: &str, weights: &str, id: usize) -> Child {
    common::maxent()
        .args(["actor", "--replay", replay, "--weights", weights])
        .args(["--actor-id", &id.to_string(), "--ship-every", "1"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

/// Waits for a `maxent learner --json` child and returns its summary (the last stdout line).
fn learner_summary(learner: Child) -> serde_json::Value {
    let out = learner.wait_with_output().unwrap();
    assert!(out.status.success(), "learner failed");
    serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap()).unwrap()
}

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
    let learner_port = common::free_port();
    let learner = common::maxent()
        .args([
            "learner",
            "--replay",
            &replay_url,
            "--publish",
            &weights_name,
            "--json",
        ])
        .args(["--listen", &format!("127.0.0.1:{learner_port}")])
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
    let grpc_weights = format!("http://127.0.0.1:{learner_port}");
    for (i, weights) in [&weights_name, &grpc_weights].into_iter().enumerate() {
        procs.0.push(actor(&replay_url, weights, i));
    }
    assert_eq!(learner_summary(learner)["updates"], updates);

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
    for actor in 0..2u32 {
        let newest = (0..s.batch.len())
            .filter(|&k| s.batch.actor_id[k] == actor)
            .map(|k| s.batch.policy_version[k])
            .max();
        assert!(
            newest.is_some_and(|v| v > 0),
            "actor {actor} (weights over {}) collected nothing with broadcast weights: {newest:?}",
            ["shm", "gRPC"][actor as usize]
        );
    }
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

/// `maxent status` against a running `up`; Ctrl-C (SIGINT to `up`) stops every process and
/// keeps the run; `up` again with the same `--out` continues it (the learner resumes).
#[test]
fn up_reports_status_stops_on_ctrl_c_and_continues() {
    let dir = common::TempDir::new("up-ctrl-c");
    let out = dir.path().join("run");
    let args = |steps: &str| -> Vec<String> {
        ["up", "--actors", "2", "--steps", steps, "--json", "--out"]
            .iter()
            .map(|s| s.to_string())
            .chain([out.display().to_string()])
            .collect()
    };
    let mut up = common::maxent()
        .args(args("100000"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let _guard = Procs(Vec::new());
    // Wait until the learner has checkpointed once (1000 updates).
    let t0 = std::time::Instant::now();
    while !out.join("learner").join("checkpoint.safetensors").exists() {
        assert!(t0.elapsed() < Duration::from_secs(120), "no checkpoint");
        std::thread::sleep(Duration::from_millis(100));
    }
    let procs: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("procs.json")).unwrap()).unwrap();
    let o = common::run(
        &[
            "status",
            "--replay",
            procs["replay"].as_str().unwrap(),
            "--learner",
            procs["learner"].as_str().unwrap(),
            "--json",
        ],
        "",
    );
    assert!(o.status.success(), "status: {}", common::stderr(&o));
    let st = common::stdout_lines(&o).pop().unwrap();
    assert_eq!(st["replay"]["ok"], true, "{st}");
    assert_eq!(st["learner"]["ok"], true, "{st}");
    assert!(
        // Info is refreshed every 2 s, so it may trail the checkpoint; it is training.
        st["learner"]["info"]["policy_version"].as_u64().unwrap() >= 1
            && st["learner"]["info"]["state"] == "training",
        "{st}"
    );

    let pids: Vec<u32> = procs["pids"]
        .as_object()
        .unwrap()
        .values()
        .map(|p| p.as_u64().unwrap() as u32)
        .collect();
    assert_eq!(pids.len(), 4);
    let ok = std::process::Command::new("kill")
        .args(["-INT", &up.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok);
    let t0 = std::time::Instant::now();
    let status = loop {
        if let Some(s) = up.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(60) {
            let _ = up.kill();
            panic!("up did not stop within 60 s of SIGINT");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(&mut up.stderr.take().unwrap(), &mut err).unwrap();
    assert!(!status.success());
    assert!(err.contains("interrupted"), "{err}");
    for pid in pids {
        assert!(
            !std::path::Path::new(&format!("/proc/{pid}")).exists()
                || std::fs::read_to_string(format!("/proc/{pid}/stat"))
                    .is_ok_and(|s| s.contains(") Z ")),
            "process {pid} still runs after up stopped"
        );
    }
    // The learner stopped on SIGTERM with a checkpoint, replay with a snapshot.
    let records = std::fs::read_to_string(out.join("learner").join("metrics.jsonl")).unwrap();
    let logged: u64 = records
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter_map(|r| r["updates"].as_u64())
        .max()
        .unwrap();

    // Where it stopped: the checkpoint SIGTERM made. Records come every 2 s, so at a few
    // hundred updates/s the last one can trail the stop by more than the margin below.
    let (_, meta) = maxent_core::sac::checkpoint::load(
        &out.join("learner").join("checkpoint.safetensors"),
        &candle_core::Device::Cpu,
    )
    .unwrap();
    let stopped_at: u64 = meta["updates"].parse().unwrap();
    assert!(
        stopped_at >= logged,
        "checkpoint at {stopped_at}, logged {logged}"
    );

    // Continue to a budget just past where it stopped.
    let inserted_before = stopped_at + 100;
    let steps = (inserted_before + 300).to_string();
    let o = common::run(
        &args(&steps).iter().map(String::as_str).collect::<Vec<_>>(),
        "",
    );
    assert!(o.status.success(), "rerun: {}", common::stderr(&o));
    let s = common::stdout_lines(&o).pop().unwrap();
    let records = std::fs::read_to_string(out.join("learner").join("metrics.jsonl")).unwrap();
    let resume = records
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|r| r["kind"] == "resume")
        .expect("the rerun's learner resumed");
    // SIGTERM made the learner checkpoint where it was: nothing lost.
    assert!(
        resume["updates"].as_u64().unwrap() >= logged,
        "resumed at {resume} but had logged {logged} updates"
    );
    assert_eq!(
        s["updates"].as_u64().unwrap(),
        inserted_before + 300 - 100,
        "{s}"
    );
}

/// The cluster benchmark at its smallest: one actor, a short window, a few versions.
#[test]
fn bench_cluster_runs_and_reports() {
    let o = common::run(
        &[
            "bench",
            "cluster",
            "--json",
            "--actors",
            "1",
            "--window",
            "0.5",
            "--versions",
            "5",
        ],
        "",
    );
    assert!(o.status.success(), "{}", common::stderr(&o));
    let lines = common::stdout_lines(&o);
    let collect = lines
        .iter()
        .find(|l| l["bench"] == "cluster_collect")
        .unwrap();
    assert!(
        collect["env_steps_per_s"].as_f64().unwrap() > 0.0,
        "{collect}"
    );
    for t in ["shm", "grpc"] {
        let b = lines
            .iter()
            .find(|l| l["bench"] == "weight_broadcast" && l["transport"] == t)
            .unwrap();
        assert!(b["applied_by_all"].as_u64().unwrap() >= 1, "{b}");
        assert!(b["all_p50_ms"].as_f64().unwrap() >= 0.0, "{b}");
    }
}

/// Prioritized replay across processes: a replay table with the prioritized sampler, a learner
/// and an actor. The learner weights its critic loss by the importance weights replay sends,
/// sends |TD| priorities back and anneals β from --per-beta-start to 1 at --updates through the
/// same calls; afterwards replay's table reports β ≈ 1 and draws non-uniformly.
#[test]
fn prioritized_replay_end_to_end_anneals_beta_in_replay() {
    let dir = common::TempDir::new("per-cluster");
    let id = std::process::id();
    let replay_name = format!("t-per-replay-{id}");
    let config = dir.path().join("replay.toml");
    std::fs::write(
        &config,
        "[[tables]]\nname = \"replay\"\nobs_dim = 3\nact_dim = 1\ncapacity = 100000\n\
         min_size_to_sample = 256\nsamples_per_insert = 256.0\nerror_buffer = 2560.0\n\
         sampler = { kind = \"prioritized\", alpha = 0.6, beta = 0.4 }\n",
    )
    .unwrap();
    let port = common::free_port();
    let mut procs = Procs(Vec::new());
    procs.0.push(
        common::maxent()
            .args(["replay", "--listen", &format!("127.0.0.1:{port}")])
            .args(["--shm", &replay_name, "--config"])
            .arg(&config)
            .arg("--data-dir")
            .arg(dir.path().join("replay"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let url = format!("http://127.0.0.1:{port}");
    common::wait_replay(&url);
    let replay_url = format!("shm://{replay_name}");
    let weights = format!("t-per-w-{id}");
    let updates = 600u64;
    let learner = common::maxent()
        .args(["learner", "--replay", &replay_url, "--publish", &weights])
        .args(["--updates", &updates.to_string(), "--per-beta-start", "0.5"])
        .args(["--eval-episodes", "1", "--json", "--out"])
        .arg(dir.path().join("learner"))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    procs.0.push(actor(&replay_url, &weights, 0));
    assert_eq!(learner_summary(learner)["updates"], updates);
    let _ = procs.0[1].kill();
    let _ = procs.0[1].wait();
    let mut c = ReplayClient::connect(&url).unwrap();
    let t = c.info(Duration::from_secs(2)).unwrap().tables.remove(0);
    let sampler: serde_json::Value = serde_json::from_str(&t.sampler).unwrap();
    assert_eq!(sampler["kind"], "prioritized", "{sampler}");
    let beta = sampler["beta"].as_f64().unwrap();
    // Annealed from 0.5 (the table's own 0.4 replaced at the first update) to 1 at the last;
    // the final few sends may still be queued when the learner exits.
    assert!(
        (0.98..=1.0).contains(&beta),
        "β {beta} after the last update ({sampler})"
    );
    // The learner's priorities reached the table: its draws are no longer uniform (the
    // probabilities of the sampled keys differ), and their weights are below 1 somewhere.
    let s = c.sample("replay", 256, Duration::from_secs(2)).unwrap();
    let (lo, hi) = s
        .probabilities
        .iter()
        .fold((f64::MAX, 0.0f64), |(l, h), &p| (l.min(p), h.max(p)));
    assert!(
        hi > 1.5 * lo,
        "sampling probabilities {lo}..{hi}: no priorities arrived"
    );
    assert!(s.batch.weights.iter().any(|&w| w < 0.99), "all weights 1");
}
