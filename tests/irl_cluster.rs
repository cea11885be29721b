//! Inverse RL as a stage of the cluster, with real processes: `maxent up --irl DEMOS` runs a
//! reward learner (`maxent reward`) beside replay, learner and actors; actors insert reward 0,
//! the learner trains on the learned reward alone, and the result is scored under the true
//! reward. The demos are `tests/data/pendulum-expert-demos.safetensors`: 25 deterministic
//! episodes (return −154.7 ± 85.8) of a SAC expert trained by `maxent train --steps 20000
//! --seed 0` and recorded by `maxent demos record --episodes 25 --seed 7`, the first two steps
//! of `scripts/irl-pendulum.sh`, which also runs the full-length check.

mod common;

use common::{maxent, pid, stderr, stdout_lines, Guard, TempDir};
use maxent_proto::client::ReplayClient;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

fn demos() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/pendulum-expert-demos.safetensors")
}

/// The last `kind: reward` record of the reward learner's metrics.
fn last_reward_record(dir: &Path) -> Option<Value> {
    std::fs::read_to_string(dir.join("reward/metrics.jsonl"))
        .ok()?
        .lines()
        .rev()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .find(|r| r["kind"] == "reward")
}

/// A short IRL run from scratch with the true reward hidden, in which the reward learner is
/// SIGKILLed once: `up` restarts it, it resumes its network and versions, and the policy
/// learned from the recovered reward scores ≥ 0.6 normalized under the true one (the full
/// run's bar is 0.8 within 100k env steps; this one has 8000).
#[test]
fn up_irl_learns_from_the_recovered_reward_and_survives_a_reward_learner_kill() {
    let tmp = TempDir::new("irl-up");
    let dir = tmp.path().join("run");
    let child = maxent()
        .args([
            "up",
            "--env",
            "Pendulum-v1",
            "--actors",
            "2",
            "--steps",
            "8000",
        ])
        .args(["--seed", "3", "--eval-every", "4000", "--json", "--irl"])
        .arg(demos())
        .arg("--out")
        .arg(&dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut up = Guard(child);
    // Kill the reward learner once it has published a few hundred versions.
    let t0 = Instant::now();
    let (killed_pid, killed_at) = loop {
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "the reward learner never got going"
        );
        if let (Some(p), Some(r)) = (pid(&dir, "reward"), last_reward_record(&dir)) {
            let v = r["version"].as_u64().unwrap();
            if v >= 300 {
                let ok = std::process::Command::new("kill")
                    .args(["-KILL", &p.to_string()])
                    .status()
                    .unwrap()
                    .success();
                assert!(ok);
                break (p, v);
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    loop {
        assert!(
            t0.elapsed() < Duration::from_secs(400),
            "reward learner not restarted"
        );
        match pid(&dir, "reward") {
            Some(p) if p != killed_pid => break,
            _ => std::thread::sleep(Duration::from_millis(100)),
        }
    }
    let child = std::mem::replace(
        &mut up.0,
        std::process::Command::new("true").spawn().unwrap(),
    );
    let out = child.wait_with_output().unwrap();
    let err = stderr(&out);
    assert!(out.status.success(), "up --irl failed: {err}");
    // The progress line shows the reward learner.
    assert!(err.contains("| reward v"), "{err}");
    let lines = stdout_lines(&out);
    let s = lines.last().expect("a summary");
    // Actors go on stepping while the learner's final evaluation runs.
    assert!(s["steps"].as_u64().is_some_and(|n| n >= 8000), "{s}");
    let irl = &s["irl"];
    assert_eq!(irl["reward_restarts"].as_u64(), Some(1), "{s}");
    let expert = irl["expert_return"].as_f64().unwrap();
    let random = irl["random_return"].as_f64().unwrap();
    assert!(
        (expert + 154.66).abs() < 0.01,
        "the fixture's mean return: {expert}"
    );
    assert!(random < -900.0, "uniform actions on Pendulum: {random}");
    let norm = irl["normalized_return"].as_f64().unwrap();
    let eval = s["eval_return_mean"].as_f64().unwrap();
    assert!(
        (norm - (eval - random) / (expert - random)).abs() < 1e-9,
        "{s}"
    );
    assert!(norm >= 0.6, "normalized return {norm} (eval {eval}); {s}");
    // The restarted reward learner went on from the killed one's network, not from version 0.
    let log = std::fs::read_to_string(dir.join("reward.log")).unwrap();
    assert!(log.contains("resumed the reward network"), "{log}");
    let last = last_reward_record(&dir).unwrap();
    assert!(last["version"].as_u64().unwrap() > killed_at, "{last}");
    // The learner trained on the learned reward: its records name reward versions, and it
    // never updated before the first one.
    let learner: Vec<Value> = std::fs::read_to_string(dir.join("learner/metrics.jsonl"))
        .unwrap()
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .filter(|r: &Value| r["kind"] == "learner")
        .collect();
    assert!(!learner.is_empty());
    assert!(
        learner
            .iter()
            .all(|r| r["reward_version"].as_u64().is_some_and(|v| v > 0)),
        "a learner record without a reward version"
    );
}

/// `--hide-reward`: what an actor inserts carries reward 0, whatever the env paid.
#[test]
fn hidden_reward_actors_insert_zero_rewards() {
    let tmp = TempDir::new("irl-hide");
    let port = common::free_port();
    let url = format!("http://127.0.0.1:{port}");
    let replay = maxent()
        .args(["replay", "--listen", &format!("127.0.0.1:{port}")])
        .arg("--data-dir")
        .arg(tmp.path().join("replay"))
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let _replay = Guard(replay);
    common::wait_replay(&url);
    for (id, hide) in [("1", true), ("2", false)] {
        let mut c = maxent();
        c.args([
            "actor",
            "--replay",
            &url,
            "--steps",
            "300",
            "--actor-id",
            id,
        ]);
        if hide {
            c.arg("--hide-reward");
        }
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let mut client = ReplayClient::connect(&url).unwrap();
    let s = client
        .sample("replay", 2000, Duration::from_secs(5))
        .unwrap()
        .batch;
    let (mut hidden, mut shown) = (0, 0);
    for i in 0..s.len() {
        match s.actor_id[i] {
            1 => {
                hidden += 1;
                assert_eq!(s.reward[i], 0.0);
            }
            2 => {
                shown += 1;
                // Pendulum's reward is −(θ² + 0.1 θ̇² + 0.001 u²): zero only exactly upright.
                assert!(s.reward[i] < 0.0);
            }
            other => panic!("actor id {other}"),
        }
    }
    assert!(hidden > 100 && shown > 100, "{hidden} {shown}");
}

/// Bad input fails at once with a message that names the problem.
#[test]
fn irl_input_errors_are_clear() {
    let tmp = TempDir::new("irl-errors");
    let missing = tmp.path().join("nope.safetensors");
    let o = maxent()
        .args(["up", "--steps", "5000", "--irl"])
        .arg(&missing)
        .arg("--out")
        .arg(tmp.path().join("a"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(stderr(&o).contains("nope.safetensors"), "{}", stderr(&o));
    let o = maxent()
        .args(["up", "--env", "CartPole-v1", "--steps", "5000", "--irl"])
        .arg(demos())
        .arg("--out")
        .arg(tmp.path().join("b"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("demos of Pendulum-v1"),
        "{}",
        stderr(&o)
    );
    let o = maxent()
        .args([
            "up",
            "--steps",
            "5000",
            "--explore",
            "bandit:sw-ucb",
            "--irl",
        ])
        .arg(demos())
        .arg("--out")
        .arg(tmp.path().join("c"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(stderr(&o).contains("hides"), "{}", stderr(&o));
    let o = maxent()
        .args(["reward", "--replay", "http://127.0.0.1:1", "--demos"])
        .arg(&missing)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(stderr(&o).contains("nope.safetensors"), "{}", stderr(&o));
    // A learner told to use a reward it cannot get gives up and says so.
    let o = maxent()
        .args([
            "learner",
            "--replay",
            "http://127.0.0.1:1",
            "--reward",
            "http://127.0.0.1:1",
        ])
        .args(["--replay-timeout", "2", "--updates", "10"])
        .arg("--out")
        .arg(tmp.path().join("d"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(stderr(&o).contains("no reward network"), "{}", stderr(&o));
    // A temperature that is not one, and a transfer reward that is not a reward network.
    let o = maxent()
        .args(["up", "--steps", "5000", "--irl-ent-coef", "0", "--irl"])
        .arg(demos())
        .arg("--out")
        .arg(tmp.path().join("e"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--irl-ent-coef"), "{}", stderr(&o));
    let o = maxent()
        .args(["up", "--steps", "5000", "--reward"])
        .arg(demos())
        .arg("--out")
        .arg(tmp.path().join("f"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--reward"), "{}", stderr(&o));
    let o = maxent()
        .args(["up", "--steps", "5000", "--reward", "x", "--irl"])
        .arg(demos())
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(stderr(&o).contains("cannot be used with"), "{}", stderr(&o));
    // Demos files that do not fit, each refused before any process starts or any run
    // directory is made, with a message that says what is wrong.
    let crafted = |name: &str, env: &str, od: usize, ad: usize, rows: usize, nan: bool| {
        let mut d = maxent_core::demos::Demos::new(env, od, ad, None);
        for i in 0..rows {
            let v = vec![if i == 0 { 12345.0 } else { 0.5 }; od];
            d.push(&v, &vec![0.1; ad], &v, -1.0, false, i + 1 == rows)
                .unwrap();
        }
        let mut bytes = d.to_bytes().unwrap();
        if nan {
            // to_bytes refuses NaN: swap the bytes of the first row's marker for NaN's.
            let marker = 12345.0f32.to_le_bytes();
            let at = bytes.windows(4).position(|w| w == marker).unwrap();
            bytes[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
        }
        let path = tmp.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        path
    };
    let not_demos = tmp.path().join("not-demos.safetensors");
    std::fs::write(&not_demos, b"{\"hello\": 1}").unwrap();
    let cases = [
        (
            crafted("dims.st", "Pendulum-v1", 4, 2, 3, false),
            "4 observation and 2 action values, Pendulum-v1 has 3 and 1",
        ),
        (
            crafted("empty.st", "Pendulum-v1", 3, 1, 0, false),
            "no transitions",
        ),
        (
            crafted("nan.st", "Pendulum-v1", 3, 1, 3, true),
            "non-finite",
        ),
        (not_demos, "not-demos.safetensors"),
    ];
    for (i, (path, want)) in cases.iter().enumerate() {
        let out = tmp.path().join(format!("bad-{i}"));
        let o = maxent()
            .args(["up", "--steps", "5000", "--irl"])
            .arg(path)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(!o.status.success(), "{}", path.display());
        let err = stderr(&o);
        assert!(err.contains(want), "{}: {err}", path.display());
        assert_eq!(
            err.matches(path.to_str().unwrap()).count(),
            1,
            "the path once: {err}"
        );
        assert!(!out.exists(), "{} left a run directory", path.display());
    }
    // A discrete-action env: said plainly, before anything starts.
    let cart = crafted("cart.st", "CartPole-v1", 4, 1, 3, false);
    let o = maxent()
        .args(["up", "--env", "CartPole-v1", "--steps", "5000", "--irl"])
        .arg(&cart)
        .arg("--out")
        .arg(tmp.path().join("cart"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(stderr(&o).contains("discrete actions"), "{}", stderr(&o));
    assert!(!tmp.path().join("cart").exists());
}
