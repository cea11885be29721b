//! `maxent env step` and `--help` as a user runs them: real process, stdin in, JSON out.

mod common;
use common::*;

#[test]
fn pendulum_hanging_at_rest_costs_pi_squared_and_truncates_at_200() {
    let actions = "0.0\n".repeat(201);
    let o = run(
        &[
            "env",
            "step",
            "--env",
            "Pendulum-v1",
            "--state",
            "3.141592653589793,0",
        ],
        &actions,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let lines = stdout_lines(&o);
    // reset obs, 200 steps, the reset after truncation, then one more step.
    assert_eq!(lines.len(), 1 + 200 + 1 + 1);
    let first = &lines[1];
    let r = first["reward"].as_f64().unwrap();
    assert!((r + std::f64::consts::PI.powi(2)).abs() < 1e-4, "{r}");
    assert_eq!(first["terminated"], false);
    assert_eq!(lines[200]["truncated"], true);
    assert_eq!(lines[199]["truncated"], false);
    assert_eq!(lines[201]["reset"], true);
}

#[test]
fn cartpole_seeded_runs_are_reproducible_and_terminate() {
    let actions = "1\n".repeat(60);
    let a = run(
        &["env", "step", "--env", "CartPole-v1", "--seed", "3"],
        &actions,
    );
    let b = run(
        &["env", "step", "--env", "CartPole-v1", "--seed", "3"],
        &actions,
    );
    assert!(a.status.success(), "{}", stderr(&a));
    assert_eq!(a.stdout, b.stdout);
    let lines = stdout_lines(&a);
    assert!(
        lines.iter().any(|l| l["terminated"] == true),
        "always pushing right tips the pole"
    );
}

#[test]
fn bad_input_gets_a_clear_error() {
    let o = run(
        &["env", "step", "--env", "Pendulum-v1", "--seed", "0"],
        "0.1\nnot-json\n",
    );
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("line 2") && e.contains("not JSON"), "{e}");
    // The step before the bad line was answered.
    assert_eq!(stdout_lines(&o).len(), 2);

    let o = run(&["env", "step", "--env", "Pendulum-v2"], "");
    assert!(!o.status.success());
    assert!(stderr(&o).contains("Pendulum-v1"), "{}", stderr(&o));

    let o = run(
        &["env", "step", "--env", "CartPole-v1", "--state", "0,0"],
        "",
    );
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("x,x_dot,theta,theta_dot"),
        "{}",
        stderr(&o)
    );

    let o = run(
        &["env", "step", "--env", "CartPole-v1", "--seed", "0"],
        "0.5\n",
    );
    assert!(!o.status.success());
    assert!(stderr(&o).contains("0 or 1"), "{}", stderr(&o));

    let o = run(
        &["env", "step", "--env", "Pendulum-v1", "--seed", "0"],
        "[1.0, 2.0]\n",
    );
    assert!(!o.status.success());
    assert!(stderr(&o).contains("expected 1 values"), "{}", stderr(&o));
}

#[test]
fn env_list_names_every_builtin_env() {
    let o = run(&["env", "list"], "");
    assert!(o.status.success());
    let ids: Vec<String> = stdout_lines(&o)
        .iter()
        .map(|l| l["id"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(
        ids,
        ["Pendulum-v1", "MountainCarContinuous-v0", "CartPole-v1"]
    );
}

#[test]
fn every_subcommand_has_help() {
    for args in [
        vec!["--help"],
        vec!["train", "--help"],
        vec!["env", "--help"],
        vec!["env", "step", "--help"],
        vec!["bench", "sac", "--help"],
        vec!["bandit", "testbed", "--help"],
        vec!["bandit", "bernoulli", "--help"],
        vec!["up", "--help"],
        vec!["learner", "--help"],
        vec!["actor", "--help"],
        vec!["replay", "--help"],
        vec!["status", "--help"],
        vec!["bench", "cluster", "--help"],
        vec!["irl", "gridworld", "--help"],
    ] {
        let o = run(&args, "");
        assert!(o.status.success(), "{args:?}");
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(out.contains("Usage:") && out.len() > 200, "{args:?}: {out}");
    }
}

/// `maxent irl gridworld` end to end: the 5×5 slip-0.2 bars with the exact expert occupancy,
/// the JSON line's keys, the heatmaps; and a clear error for bad input.
#[test]
fn irl_gridworld_recovers_the_reward() {
    let dir = common::TempDir::new("irl");
    let out = dir.path().join("irl");
    let o = run(
        &[
            "irl",
            "gridworld",
            "--exact-expert",
            "--seed",
            "0",
            "--json",
            "--out",
            out.to_str().unwrap(),
        ],
        "",
    );
    assert!(o.status.success(), "{}", common::stderr(&o));
    // With --json the last stdout line is the JSON summary (the progress lines come first).
    let text = String::from_utf8_lossy(&o.stdout).into_owned();
    let m: serde_json::Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    assert!(m["iterations"].as_u64().unwrap() <= 1000, "{m}");
    assert!(m["visitation_gap_inf"].as_f64().unwrap() < 1e-3, "{m}");
    assert!(m["pearson"].as_f64().unwrap() > 0.99, "{m}");
    assert!(m["normalized_return"].as_f64().unwrap() >= 0.999, "{m}");
    assert!(m["evd"].as_f64().unwrap().is_finite(), "{m}");
    for png in ["irl_true_reward.png", "irl_learned_reward.png"] {
        assert!(out.join(png).exists(), "{png}");
    }
    let o = run(&["irl", "gridworld", "--slip", "1.5"], "");
    assert!(!o.status.success());
    assert!(
        common::stderr(&o).contains("slip"),
        "{}",
        common::stderr(&o)
    );
}

/// A host that accepts connections and never answers (a hung simulator): `env step` and an
/// actor each fail with an error naming the host after their deadline (`--env-timeout 1`),
/// instead of hanging.
#[test]
fn a_host_that_never_answers_fails_after_the_deadline() {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    // Holds every connection open, reads nothing, writes nothing; ends with the test process.
    std::thread::spawn(move || {
        let mut held = Vec::new();
        for c in listener.incoming().flatten() {
            held.push(c);
        }
    });
    let url = format!("grpc://{addr}/Pendulum-v1");
    let t0 = std::time::Instant::now();
    let o = common::run(
        &["env", "step", "--env", &url, "--env-timeout", "1"],
        "[0.0]\n",
    );
    let took = t0.elapsed();
    assert!(!o.status.success());
    let e = common::stderr(&o);
    assert!(e.contains(&addr.to_string()), "{e}");
    assert!(e.contains("unavailable"), "{e}");
    assert!(took < std::time::Duration::from_secs(20), "took {took:?}");
    let t0 = std::time::Instant::now();
    let o = common::run(
        &[
            "actor",
            "--replay",
            "http://127.0.0.1:9",
            "--env",
            &url,
            "--env-timeout",
            "1",
            "--steps",
            "10",
        ],
        "",
    );
    assert!(!o.status.success());
    let e = common::stderr(&o);
    assert!(
        e.contains("unavailable") && e.contains(&addr.to_string()),
        "{e}"
    );
    assert!(t0.elapsed() < std::time::Duration::from_secs(20));
}
