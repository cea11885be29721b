//! The Python client (clients/python) against the real processes: Gymnasium's own Pendulum-v1
//! driven by `maxent serve` scores what `maxent train` measured in-process for the same
//! checkpoint, and the Python actor's transitions all land in `maxent replay`.
//!
//! The Python comes from `MAXENT_PYTHON`, else `clients/python/.venv/bin/python` (made by
//! `clients/python/setup-venv.sh`), else `python3`, whichever imports grpc, gymnasium and numpy.
//! Without one the tests print a "skipped: …" line and pass, unless `MAXENT_REQUIRE_PYTHON=1`
//! (as CI sets it), where they fail.

mod common;

use common::TempDir;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("cli/ has a parent")
        .to_path_buf()
}

fn client_dir() -> PathBuf {
    repo_root().join("clients/python")
}

/// Whether `py` runs and imports what the examples need.
fn usable(py: &Path) -> Result<(), String> {
    match Command::new(py)
        .args(["-c", "import grpc, gymnasium, numpy, google.protobuf"])
        .output()
    {
        Ok(o) if o.status.success() => Ok(()),
        Ok(o) => Err(format!(
            "{} cannot import grpc, gymnasium, numpy: {}",
            py.display(),
            String::from_utf8_lossy(&o.stderr).trim()
        )),
        Err(e) => Err(format!("{} does not run: {e}", py.display())),
    }
}

/// The Python to run the examples with, or `None` (after saying so) when the test is skipped.
fn python(test: &str) -> Option<PathBuf> {
    let found = if let Some(p) = std::env::var_os("MAXENT_PYTHON") {
        let p = PathBuf::from(p);
        usable(&p)
            .map(|_| p)
            .map_err(|e| format!("MAXENT_PYTHON: {e}"))
    } else {
        let venv = client_dir().join(".venv/bin/python");
        if venv.exists() {
            usable(&venv).map(|_| venv)
        } else {
            let p = PathBuf::from("python3");
            usable(&p).map(|_| p).map_err(|e| {
                format!("{e}; no clients/python/.venv either (bash clients/python/setup-venv.sh)")
            })
        }
    };
    match found {
        Ok(p) => Some(p),
        Err(why) if std::env::var("MAXENT_REQUIRE_PYTHON").as_deref() == Ok("1") => {
            panic!("{test}: MAXENT_REQUIRE_PYTHON=1 but no usable Python: {why}")
        }
        Err(why) => {
            // Straight to the process's stderr, past the test harness's capture, so that a
            // skip shows in a plain `cargo test`.
            let _ = writeln!(
                std::io::stderr(),
                "\n*** skipped: {test}: no Python with grpc, gymnasium and numpy ({why}). \
                 Run `bash clients/python/setup-venv.sh` or set MAXENT_PYTHON; \
                 MAXENT_REQUIRE_PYTHON=1 makes this a failure. ***\n"
            );
            None
        }
    }
}

/// A `maxent` server process, killed when dropped.
struct Server(Child);

impl Server {
    fn start(args: &[&str], log: &Path) -> Server {
        let err = std::fs::File::create(log).expect("log file");
        let child = common::maxent()
            .args(args)
            .stdout(Stdio::null())
            .stderr(err)
            .spawn()
            .expect("maxent starts");
        Server(child)
    }

    /// Waits until `port` accepts connections (at most 60 s), failing if the server exits.
    fn wait_port(&mut self, port: u16, log: &Path) {
        let t0 = Instant::now();
        loop {
            if let Some(st) = self.0.try_wait().expect("try_wait") {
                panic!(
                    "server exited with {st} before listening:\n{}",
                    std::fs::read_to_string(log).unwrap_or_default()
                );
            }
            if std::net::TcpStream::connect(("127.0.0.1", port)).is_ok() {
                return;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(60),
                "server did not listen on {port} within 60 s:\n{}",
                std::fs::read_to_string(log).unwrap_or_default()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// How long a Python program may run before it counts as hung.
const PYTHON_LIMIT_S: u64 = 300;

/// A Python command that cannot stall the run: coreutils `timeout` sends SIGABRT at
/// [`PYTHON_LIMIT_S`] (SIGKILL 10 s later), and `PYTHONFAULTHANDLER=1` makes Python answer the
/// SIGABRT by printing every thread's traceback to stderr, so a hang is diagnosable from the
/// test's output alone.
fn python_command(py: &Path) -> Command {
    let mut c = Command::new("timeout");
    c.args([
        "--signal=ABRT",
        "--kill-after=10",
        &PYTHON_LIMIT_S.to_string(),
    ])
    .arg(py)
    .env("PYTHONFAULTHANDLER", "1")
    .stdin(Stdio::null());
    c
}

/// Fails with the program's output unless it exited 0; a hang (`timeout`'s status 124) says so,
/// with the last lines of stdout and the thread dump in stderr.
fn assert_exited(o: &Output, what: &str) {
    if o.status.code() == Some(124) {
        let out = String::from_utf8_lossy(&o.stdout);
        let tail: Vec<&str> = out.lines().rev().take(10).collect();
        panic!(
            "{what} HUNG: still running after {PYTHON_LIMIT_S} s, killed with SIGABRT.\n\
             last lines of stdout (newest first):\n{}\n\
             stderr (ends with faulthandler's dump of every thread):\n{}",
            tail.join("\n"),
            String::from_utf8_lossy(&o.stderr)
        );
    }
    assert!(
        o.status.success(),
        "{what} failed ({}):\nstdout: {}\nstderr: {}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

fn last_json(o: &Output, what: &str) -> serde_json::Value {
    assert_exited(o, what);
    let out = String::from_utf8_lossy(&o.stdout);
    let line = out
        .lines()
        .rev()
        .find(|l| l.trim_start().starts_with('{'))
        .unwrap_or_else(|| panic!("{what} printed no JSON line: {out}"));
    serde_json::from_str(line).unwrap_or_else(|e| panic!("{what}: not JSON: {line:?}: {e}"))
}

/// Runs an example script under [`python_command`].
fn run_python(py: &Path, script: &str, args: &[&str]) -> Output {
    python_command(py)
        .arg(client_dir().join("examples").join(script))
        .args(args)
        .current_dir(client_dir())
        .output()
        .expect("python runs")
}

fn f(v: &serde_json::Value, k: &str) -> f64 {
    v[k].as_f64()
        .unwrap_or_else(|| panic!("no number {k:?} in {v}"))
}

/// Train a short Pendulum-v1 checkpoint, serve it, and run Gymnasium's own Pendulum-v1 with the
/// service's deterministic actions. From the same start states as the in-process evaluation
/// (`--starts maxent`) the mean return must agree within the noise of 10 episodes; from
/// Gymnasium's own seeded resets (other draws of the same distribution) within the noise of
/// the difference of two 10-episode means.
#[test]
fn gymnasium_rollout_matches_in_process_eval() {
    let Some(py) = python("gymnasium_rollout_matches_in_process_eval") else {
        return;
    };
    let dir = TempDir::new("pyclient-rollout");
    let run_dir = dir.path().join("run");
    let run_s = run_dir.to_str().unwrap();
    let t0 = Instant::now();
    let o = common::run(
        &[
            "train",
            "--env",
            "Pendulum-v1",
            "--steps",
            "4000",
            "--seed",
            "0",
            // The old one-thread order gives this seed a policy that holds its swing-up from
            // these starts. The overlapped run's 4000-step policy is marginal there: it fails
            // 7 of the 10 episodes of `maxent eval --seed 0`. Rounding differences between
            // Gymnasium's float64 Pendulum and the built-in one then flip whole episodes, so
            // the comparison would measure that chaos and not the service.
            "--sequential",
            "--out",
            run_s,
            "--json",
        ],
        "",
    );
    let train = last_json(&o, "maxent train");
    let (in_mean, in_std) = (f(&train, "eval_return_mean"), f(&train, "eval_return_std"));
    eprintln!(
        "trained in {:.1} s: in-process eval {in_mean:.2} ± {in_std:.2}",
        t0.elapsed().as_secs_f64()
    );
    assert!(run_dir.join("checkpoint.safetensors").exists());

    let port = common::free_port();
    let addr = format!("127.0.0.1:{port}");
    let log = dir.path().join("serve.log");
    let uds = dir.path().join("policy.sock");
    let uds_s = uds.to_str().unwrap();
    let mut serve = Server::start(
        &[
            "serve",
            "--checkpoint",
            run_s,
            "--listen",
            &addr,
            "--uds",
            uds_s,
        ],
        &log,
    );
    serve.wait_port(port, &log);
    let url = format!("http://{addr}");
    // The same-starts rollout goes through the server's Unix socket (grpcio's unix:PATH
    // target), the other through TCP: both transports serve the same policy.
    let unix = format!("unix:{uds_s}");

    let mut results = Vec::new();
    for (starts, target) in [("maxent", &unix), ("gymnasium", &url)] {
        let o = run_python(
            &py,
            "pendulum_rollout.py",
            &[
                "--addr",
                target,
                "--episodes",
                "10",
                "--seed",
                "0",
                "--starts",
                starts,
            ],
        );
        let r = last_json(&o, "pendulum_rollout.py");
        assert_eq!(r["episodes"], 10, "{r}");
        assert_eq!(r["steps"], 2000, "200 steps an episode: {r}");
        let (m, s) = (f(&r, "mean_return"), f(&r, "std_return"));
        eprintln!(
            "rollout --starts {starts}: {m:.2} ± {s:.2} (in-process {in_mean:.2} ± {in_std:.2}, \
             Δ = {:.3e})",
            m - in_mean
        );
        results.push((starts, m, s));
    }
    let n = 10f64;
    // Same start states: only float rounding differs, so the noise of one 10-episode mean bounds it.
    let (_, m, s) = results[0];
    let tol = 3.0 * s.max(in_std) / n.sqrt() + 5.0;
    assert!(
        (m - in_mean).abs() <= tol,
        "same starts: Gymnasium rollout {m:.2} vs in-process {in_mean:.2}, |Δ| > {tol:.2}"
    );
    // Independent starts: two independent 10-episode means.
    let (_, m, s) = results[1];
    let tol = 3.0 * ((s * s + in_std * in_std) / n).sqrt() + 5.0;
    assert!(
        (m - in_mean).abs() <= tol,
        "Gymnasium's resets: rollout {m:.2} vs in-process {in_mean:.2}, |Δ| > {tol:.2}"
    );
}

/// The Python actor ships N Gymnasium steps to a real replay service, through its Unix socket
/// (`--uds`, `unix:PATH`): Info over TCP counts N inserted, and sampled transitions carry the
/// actor's tags and Pendulum's layout.
#[test]
fn gym_actor_fills_replay() {
    let Some(py) = python("gym_actor_fills_replay") else {
        return;
    };
    let dir = TempDir::new("pyclient-actor");
    let port = common::free_port();
    let addr = format!("127.0.0.1:{port}");
    let data = dir.path().join("data");
    let log = dir.path().join("replay.log");
    let sock = dir.path().join("replay.sock");
    let mut replay = Server::start(
        &[
            "replay",
            "--listen",
            &addr,
            "--data-dir",
            data.to_str().unwrap(),
            "--env",
            "Pendulum-v1",
            "--uds",
            sock.to_str().unwrap(),
        ],
        &log,
    );
    replay.wait_port(port, &log);
    let url = format!("http://{addr}");
    common::wait_replay(&url);
    let unix = format!("unix:{}", sock.display());

    let steps = 1000u64;
    let o = run_python(
        &py,
        "gym_actor.py",
        &[
            "--replay",
            &unix,
            "--env",
            "Pendulum-v1",
            "--steps",
            &steps.to_string(),
            "--actor-id",
            "5",
            "--batch-size",
            "128",
        ],
    );
    let s = last_json(&o, "gym_actor.py");
    eprintln!("gym_actor.py: {s}");
    assert_eq!(s["inserted"], steps, "{s}");
    assert_eq!(s["batches"], steps.div_ceil(128), "{s}");
    assert_eq!(s["episodes"], 5, "Pendulum truncates every 200 steps: {s}");
    assert_eq!(s["truncated"], 5, "{s}");
    assert_eq!(s["terminated"], 0, "{s}");

    let mut c = maxent_proto::client::ReplayClient::connect(&url).unwrap();
    let info = c.info(Duration::from_secs(5)).expect("info");
    let t = info
        .tables
        .iter()
        .find(|t| t.name == "replay")
        .expect("the default table");
    assert_eq!(t.inserted, steps, "{info:?}");
    assert_eq!(t.size, steps, "{info:?}");

    let b = c
        .sample("replay", 512, Duration::from_secs(5))
        .expect("sample")
        .batch;
    assert_eq!((b.obs_dim, b.act_dim), (3, 1));
    for i in 0..b.len() {
        assert_eq!(b.actor_id[i], 5);
        assert_eq!(b.episode_id[i] >> 32, 5);
        assert!(b.episode_id[i] & 0xffff_ffff < 5);
        assert_eq!(b.policy_version[i], 0);
        assert!(!b.terminated[i]);
        for o in [&b.obs[3 * i..3 * i + 3], &b.next_obs[3 * i..3 * i + 3]] {
            let r = o[0] * o[0] + o[1] * o[1];
            assert!((r - 1.0).abs() < 1e-4, "cos²+sin² = {r}: {o:?}");
            assert!(o[2].abs() <= 8.0);
        }
        assert!(b.action[i].abs() <= 2.0, "{}", b.action[i]);
        assert!(
            b.reward[i] <= 0.0 && b.reward[i] >= -16.3,
            "{}",
            b.reward[i]
        );
    }
}

/// The package's own unit tests (clients/python/tests, against in-process fake services).
#[test]
fn python_unit_tests() {
    let Some(py) = python("python_unit_tests") else {
        return;
    };
    let o = python_command(&py)
        .args(["-m", "unittest", "discover", "-s", "tests"])
        .current_dir(client_dir())
        .output()
        .expect("python runs");
    assert_exited(&o, "python -m unittest");
}

/// A Python env host (`python -m maxent_client.env_host`), killed when dropped.
struct EnvHost {
    child: Child,
    addr: String,
}

impl EnvHost {
    fn start(py: &Path) -> EnvHost {
        let scratch = std::env::temp_dir();
        let mut child = Command::new(py)
            .args(["-m", "maxent_client.env_host", "--listen", "127.0.0.1:0"])
            .env("PYTHONPATH", client_dir())
            .current_dir(scratch)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("the env host starts");
        let mut line = String::new();
        std::io::BufRead::read_line(
            &mut std::io::BufReader::new(child.stdout.take().unwrap()),
            &mut line,
        )
        .expect("the env host's ready line");
        let v: serde_json::Value = serde_json::from_str(&line).expect("a JSON ready line");
        let addr = v["listening"].as_str().expect("listening").to_string();
        EnvHost { child, addr }
    }
}

impl Drop for EnvHost {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `maxent env step --env grpc://HOST:PORT/Pendulum-v1` through the Python env host gives
/// Gymnasium's own numbers: the same observations, rewards and flags as `gymnasium.make` reset
/// with the same seed and stepped with the same actions, across an episode's end (truncation
/// at 200, the final observation, then the next episode's start). A bad action is refused with
/// the host's message.
#[test]
fn env_step_through_the_protocol_gives_gymnasiums_numbers() {
    let Some(py) = python("env_step_through_the_protocol_gives_gymnasiums_numbers") else {
        return;
    };
    let host = EnvHost::start(&py);
    let actions: Vec<f64> = (0..230)
        .map(|i| ((i * 37) % 9) as f64 / 2.0 - 2.0)
        .collect();
    let stdin: String = actions.iter().map(|a| format!("[{a}]\n")).collect();
    let url = format!("grpc://{}/Pendulum-v1", host.addr);
    let o = common::run(&["env", "step", "--env", &url, "--seed", "3"], &stdin);
    assert!(o.status.success(), "{}", common::stderr(&o));
    let ours = common::stdout_lines(&o);
    // The reference: Gymnasium's Pendulum-v1 in the same Python, no protocol in between.
    let script = format!(
        r#"
import json, gymnasium as gym
env = gym.make("Pendulum-v1")
obs, _ = env.reset(seed=3)
print(json.dumps({{"obs": obs.tolist()}}))
for a in {actions:?}:
    obs, r, term, trunc, _ = env.step([a])
    print(json.dumps({{"obs": obs.tolist(), "reward": float(r), "terminated": bool(term), "truncated": bool(trunc)}}))
    if term or trunc:
        obs, _ = env.reset()
        print(json.dumps({{"obs": obs.tolist(), "reset": True}}))
"#
    );
    let r = Command::new(&py)
        .args(["-c", &script])
        .output()
        .expect("python runs");
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let theirs: Vec<serde_json::Value> = String::from_utf8_lossy(&r.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(
        ours.len(),
        theirs.len(),
        "one line per step, plus the resets"
    );
    assert_eq!(
        ours.len(),
        1 + 230 + 1,
        "one episode end (truncation at 200)"
    );
    for (i, (a, b)) in ours.iter().zip(&theirs).enumerate() {
        for k in ["reward", "terminated", "truncated", "reset"] {
            if k == "reward" {
                let (x, y) = (a[k].as_f64(), b[k].as_f64());
                assert_eq!(x.is_some(), y.is_some(), "line {i}: {a} vs {b}");
                if let (Some(x), Some(y)) = (x, y) {
                    assert!((x - y).abs() < 1e-5, "line {i}: reward {x} vs {y}");
                }
            } else {
                assert_eq!(a[k], b[k], "line {i}: {k}");
            }
        }
        let (x, y) = (a["obs"].as_array().unwrap(), b["obs"].as_array().unwrap());
        assert_eq!(x.len(), 3);
        for (u, v) in x.iter().zip(y) {
            let (u, v) = (u.as_f64().unwrap(), v.as_f64().unwrap());
            assert!((u - v).abs() < 1e-5, "line {i}: obs {x:?} vs {y:?}");
        }
    }
    assert_eq!(ours[200]["truncated"], true);
    assert_eq!(ours[201]["reset"], true);
    // An action outside Pendulum's [-2, 2]: the host's INVALID_ARGUMENT, with its message.
    let o = common::run(&["env", "step", "--env", &url, "--seed", "3"], "[5.0]\n");
    assert!(!o.status.success());
    let e = common::stderr(&o);
    assert!(
        e.contains("InvalidArgument") && e.contains("stdin line 1"),
        "{e}"
    );
}

/// `maxent` with MAXENT_PYTHON set to `py`, as a user who named the interpreter would run it.
fn maxent_with(py: &Path) -> Command {
    let mut c = common::maxent();
    c.env("MAXENT_PYTHON", py);
    c
}

/// The pids of `pid`'s child processes.
fn children(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return out;
    };
    for t in tasks.flatten() {
        if let Ok(s) = std::fs::read_to_string(t.path().join("children")) {
            out.extend(s.split_whitespace().filter_map(|p| p.parse::<u32>().ok()));
        }
    }
    out
}

/// Pendulum-v1's dynamics (Gymnasium's constants): whether `next` follows from `obs` under
/// action `u`, and the reward is the one Gymnasium gives. A `next_obs` from another episode, or
/// a start state stored as a successor, fails it.
fn pendulum_step_is_physical(obs: &[f32], u: f32, reward: f32, next: &[f32]) -> bool {
    let (g, m, l, dt) = (10.0f64, 1.0f64, 1.0f64, 0.05f64);
    let th = (obs[1] as f64).atan2(obs[0] as f64);
    let thdot = obs[2] as f64;
    let u = (u as f64).clamp(-2.0, 2.0);
    let norm = |x: f64| {
        (x + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI
    };
    let cost = norm(th).powi(2) + 0.1 * thdot.powi(2) + 0.001 * u.powi(2);
    let newthdot =
        (thdot + (3.0 * g / (2.0 * l) * th.sin() + 3.0 / (m * l * l) * u) * dt).clamp(-8.0, 8.0);
    let newth = th + newthdot * dt;
    (next[2] as f64 - newthdot).abs() < 1e-3
        && (next[0] as f64 - newth.cos()).abs() < 1e-3
        && (next[1] as f64 - newth.sin()).abs() < 1e-3
        && (reward as f64 + cost).abs() < 1e-3
}

/// `maxent train --env gym:Pendulum-v1`: the Python env host is started and supervised by the
/// run itself (no host started by the test), and SAC learns through it as it does on the
/// built-in Pendulum-v1: same preset, same seed, 10000 steps, and each run's best periodic
/// evaluation (every 1000 steps, 5 episodes) at −300 or better, where random is ≈ −1200
/// (3-seed parity at full length: bench/parity_gym.sh). Not the final evaluation: a run's
/// policy can be caught at a bad moment. At 8000 steps on an AVX-512 Xeon, seed 0 through the
/// host evaluated −1335 ± 546 while its training episodes were at −300 to −440; at 10000 on an
/// AVX2 EPYC the built-in run was at −130 to −126 from 3000 to 6000 steps, then fell to −1282
/// by 10000 (the floating-point rounding differs between those machines' gemm kernels, so
/// their runs differ). `env step --env gym:…` gives the same numbers as the grpc:// URL of a
/// host started by hand.
#[test]
fn train_learns_pendulum_through_a_python_host_it_starts() {
    let Some(py) = python("train_learns_pendulum_through_a_python_host_it_starts") else {
        return;
    };
    let dir = TempDir::new("train-gym-pendulum");
    let mut evals = Vec::new();
    for env in ["gym:Pendulum-v1", "Pendulum-v1"] {
        let out = dir.path().join(env.replace(':', "_"));
        let o = maxent_with(&py)
            .args(["train", "--env", env, "--steps", "10000", "--seed", "0"])
            .args(["--eval-episodes", "5", "--json", "--out"])
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{env}: {}", common::stderr(&o));
        let s = common::stdout_lines(&o).pop().unwrap();
        assert_eq!(s["env"], env);
        assert_eq!(s["steps"], 10000);
        let curve: Vec<f64> = common::eval_curve(&out)
            .into_iter()
            .map(|(_, r)| r)
            .collect();
        assert_eq!(
            curve.len(),
            10,
            "{env}: one evaluation per 1000 steps: {curve:?}"
        );
        evals.push((curve.iter().copied().fold(f64::MIN, f64::max), curve));
    }
    let ((remote, remote_curve), (local, local_curve)) = (&evals[0], &evals[1]);
    assert!(
        *remote >= -300.0,
        "gym:Pendulum-v1 did not learn: best eval {remote} of {remote_curve:?}"
    );
    assert!(
        *local >= -300.0,
        "Pendulum-v1 did not learn: best eval {local} of {local_curve:?}"
    );
    // No host outlives the run.
    let stray = Command::new("pgrep")
        .args(["-f", "maxent_client.env_host --listen 127.0.0.1:0"])
        .output();
    if let Ok(o) = stray {
        let pids = String::from_utf8_lossy(&o.stdout);
        for p in pids.split_whitespace() {
            // Hosts of other tests running at once have a live parent; ours would be orphans.
            let stat = std::fs::read_to_string(format!("/proc/{p}/stat")).unwrap_or_default();
            let ppid = stat
                .rsplit(')')
                .next()
                .and_then(|r| r.split_whitespace().nth(1));
            assert_ne!(ppid, Some("1"), "an orphaned env host: {p}");
        }
    }

    // env step: gym: and a hand-started host's grpc:// URL agree line for line.
    let host = EnvHost::start(&py);
    let stdin: String = (0..210)
        .map(|i| format!("[{}]\n", (i % 5) as f64 - 2.0))
        .collect();
    let url = format!("grpc://{}/Pendulum-v1", host.addr);
    let a = maxent_with(&py)
        .args(["env", "step", "--env", "gym:Pendulum-v1", "--seed", "4"])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .and_then(|mut c| {
            c.stdin.take().unwrap().write_all(stdin.as_bytes())?;
            c.wait_with_output()
        })
        .unwrap();
    assert!(a.status.success(), "{}", common::stderr(&a));
    let b = common::run(&["env", "step", "--env", &url, "--seed", "4"], &stdin);
    assert!(b.status.success(), "{}", common::stderr(&b));
    assert_eq!(common::stdout_lines(&a), common::stdout_lines(&b));
    assert_eq!(common::stdout_lines(&a).len(), 1 + 210 + 1);

    // Through gym: the steps go over the host's local step socket: a refused action gets the
    // same status there, and the socket's private directory goes when the process ends.
    let c = maxent_with(&py)
        .args(["env", "step", "--env", "gym:Pendulum-v1"])
        .env("RUST_LOG", "maxent_proto=info")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pid = c.id();
    let c = {
        let mut c = c;
        c.stdin
            .take()
            .unwrap()
            .write_all(b"[0.5]\n[5.0]\n")
            .unwrap();
        c.wait_with_output().unwrap()
    };
    assert!(!c.status.success());
    let e = common::stderr(&c);
    assert!(
        e.contains("step_socket=Some("),
        "the host opened a step socket: {e}"
    );
    assert!(
        e.contains("InvalidArgument")
            && e.contains("outside the action space")
            && e.contains("stdin line 2"),
        "{e}"
    );
    let dir = std::env::temp_dir().join(format!("maxent-env-{pid}-0"));
    assert!(!dir.exists(), "{} left behind", dir.display());
}

/// A MuJoCo env with 6 action dimensions, end to end: `train --env gym:HalfCheetah-v5` for a
/// few thousand steps picks rl-zoo's preset by the id inside the name (learning_starts 10000,
/// overridden here to fit CI), builds a 17 → 6 policy from the host's spaces, updates, checkpoints
/// and evaluates through the host, and `demos record` replays the checkpoint on it.
#[test]
fn halfcheetah_smoke_through_the_python_host() {
    let Some(py) = python("halfcheetah_smoke_through_the_python_host") else {
        return;
    };
    let dir = TempDir::new("train-gym-halfcheetah");
    let out = dir.path().join("run");
    let o = maxent_with(&py)
        .args(["train", "--env", "gym:HalfCheetah-v5", "--steps", "3000"])
        .args([
            "--learning-starts",
            "1000",
            "--eval-episodes",
            "2",
            "--json",
        ])
        .args(["--envs", "2", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", common::stderr(&o));
    let s = common::stdout_lines(&o).pop().unwrap();
    assert_eq!(s["env"], "gym:HalfCheetah-v5");
    assert_eq!(s["steps"], 3000);
    // One update per vector step past learning_starts (train_freq 1, gradient_steps 1, as SB3
    // counts train_freq with K copies): 2000 env steps of K = 2.
    let updates = s["updates"].as_u64().unwrap();
    assert!((995..=1000).contains(&updates), "updates {updates}");
    let ret = s["eval_return_mean"].as_f64().unwrap();
    assert!(ret.is_finite(), "{s}");
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("config.json")).unwrap()).unwrap();
    assert_eq!(cfg["sac"]["learning_starts"], 1000);
    assert_eq!(cfg["steps"], 3000);
    // The checkpoint acts on the env it was trained on, through the host.
    let demos = dir.path().join("demos.safetensors");
    let o = maxent_with(&py)
        .args(["demos", "record", "--checkpoint"])
        .arg(&out)
        .args(["--episodes", "1", "--json", "--out"])
        .arg(&demos)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", common::stderr(&o));
    let r = common::stdout_lines(&o).pop().unwrap();
    assert_eq!(r["env"], "gym:HalfCheetah-v5");
    assert_eq!(r["transitions"], 1000, "HalfCheetah's time limit: {r}");
}

/// The Python host SIGKILLed mid-episode under a real actor (`maxent actor --env
/// gym:Pendulum-v1` shipping to a real replay process): the actor starts another host, begins
/// new episodes in every copy and finishes its steps; everything it stepped is acked, and every
/// transition in replay is physical (its next_obs and reward follow from its obs and action under
/// Pendulum's dynamics), so no transition straddles the break.
#[test]
fn actor_survives_its_env_host_being_killed() {
    let Some(py) = python("actor_survives_its_env_host_being_killed") else {
        return;
    };
    let dir = TempDir::new("actor-host-killed");
    let port = common::free_port();
    let url = format!("http://127.0.0.1:{port}");
    let mut replay = common::maxent()
        .args([
            "replay",
            "--listen",
            &format!("127.0.0.1:{port}"),
            "--data-dir",
        ])
        .arg(dir.path())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    common::wait_replay(&url);
    let steps = 6000u64;
    let actor = maxent_with(&py)
        .args(["actor", "--replay", &url, "--env", "gym:Pendulum-v1"])
        .args([
            "--envs",
            "2",
            "--steps",
            &steps.to_string(),
            "--ship-every",
            "20",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut c = maxent_proto::client::ReplayClient::connect(&url).unwrap();
    let t0 = Instant::now();
    let inserted = |c: &mut maxent_proto::client::ReplayClient| {
        c.info(Duration::from_secs(1))
            .map(|i| i.tables[0].inserted)
            .unwrap_or(0)
    };
    while inserted(&mut c) < 1000 {
        assert!(
            t0.elapsed() < Duration::from_secs(90),
            "actor shipped nothing"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let hosts = children(actor.id());
    assert_eq!(hosts.len(), 1, "one env host under the actor: {hosts:?}");
    // SAFETY: signalling a process this test's child started.
    unsafe {
        libc::kill(hosts[0] as libc::pid_t, libc::SIGKILL);
    }
    let out = actor.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "actor failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap()).unwrap();
    assert_eq!(summary["env_steps"], steps);
    assert_eq!(summary["acked"], steps);
    assert_eq!(summary["env_reconnects"], 1, "{summary}");
    assert_eq!(summary["episodes_abandoned"], 2, "{summary}");
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(log.contains("environment lost"), "{log}");
    assert_eq!(inserted(&mut c), steps);
    // Sample the table many times over: every transition is a real Pendulum step.
    let mut checked = 0;
    for _ in 0..40 {
        let s = c
            .sample("replay", 512, Duration::from_secs(2))
            .unwrap()
            .batch;
        for i in 0..s.len() {
            let (o, n) = (&s.obs[i * 3..i * 3 + 3], &s.next_obs[i * 3..i * 3 + 3]);
            assert!(
                pendulum_step_is_physical(o, s.action[i], s.reward[i], n),
                "transition {o:?} --{}--> {n:?} (reward {}) is not a Pendulum step",
                s.action[i],
                s.reward[i]
            );
            checked += 1;
        }
    }
    assert_eq!(checked, 40 * 512);
    let _ = replay.kill();
    let _ = replay.wait();
}

/// A user's own environment, unknown to maxent: `clients/python/examples/user_env/point_mass.py`
/// registers `PointMass-v0` when imported, and its preset file names it in Gymnasium's
/// `module:EnvId` form. `train --preset FILE` runs it through a host it starts (the module found
/// on PYTHONPATH), `eval` evaluates the checkpoint on it and writes the first episode as an
/// animated GIF from the env's `rgb_array` frames; a built-in env, which does not render, is
/// refused with a message.
#[test]
fn a_users_env_trains_evaluates_and_renders_to_a_gif() {
    let Some(py) = python("a_users_env_trains_evaluates_and_renders_to_a_gif") else {
        return;
    };
    let dir = TempDir::new("user-env");
    let run = dir.path().join("run");
    let user = client_dir().join("examples/user_env");
    let o = maxent_with(&py)
        .env("PYTHONPATH", &user)
        .args(["train", "--preset"])
        .arg(user.join("point_mass.toml"))
        .args([
            "--steps",
            "400",
            "--learning-starts",
            "200",
            "--eval-episodes",
            "2",
        ])
        .args(["--json", "--out"])
        .arg(&run)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", common::stderr(&o));
    let s = common::stdout_lines(&o).pop().unwrap();
    assert_eq!(s["env"], "gym:point_mass:PointMass-v0");
    let gif = dir.path().join("episode.gif");
    // The checkpoint alone may not make maxent import the module it names.
    let o = maxent_with(&py)
        .env("PYTHONPATH", &user)
        .args(["eval", "--checkpoint"])
        .arg(&run)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(
        common::stderr(&o).contains("pass --env gym:point_mass:PointMass-v0"),
        "{}",
        common::stderr(&o)
    );
    let o = maxent_with(&py)
        .env("PYTHONPATH", &user)
        .args([
            "eval",
            "--env",
            "gym:point_mass:PointMass-v0",
            "--checkpoint",
        ])
        .arg(&run)
        .args(["--episodes", "3", "--json", "--video"])
        .arg(&gif)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", common::stderr(&o));
    let e = common::stdout_lines(&o).pop().unwrap();
    assert_eq!(e["env"], "gym:point_mass:PointMass-v0");
    assert_eq!(e["returns"].as_array().unwrap().len(), 3);
    let bytes = std::fs::read(&gif).unwrap();
    assert_eq!(&bytes[..6], b"GIF89a");
    assert_eq!(
        u16::from_le_bytes([bytes[6], bytes[7]]),
        64,
        "the env's 64-pixel frames"
    );
    assert_eq!(*bytes.last().unwrap(), 0x3B, "the trailer");
    assert!(
        common::stderr(&o).contains("frames of 64×64"),
        "{}",
        common::stderr(&o)
    );
    // The built-in envs draw nothing: a clear refusal, not an empty file.
    let o = common::run(
        &[
            "eval",
            "--checkpoint",
            run.to_str().unwrap(),
            "--env",
            "Pendulum-v1",
        ],
        "",
    );
    assert!(!o.status.success(), "a 6-dim obs policy on Pendulum");
    let no = dir.path().join("none.gif");
    let pend = dir.path().join("pend");
    let o = common::run(
        &[
            "train",
            "--env",
            "Pendulum-v1",
            "--steps",
            "200",
            "--out",
            pend.to_str().unwrap(),
        ],
        "",
    );
    assert!(o.status.success(), "{}", common::stderr(&o));
    let o = common::run(
        &[
            "eval",
            "--checkpoint",
            pend.to_str().unwrap(),
            "--video",
            no.to_str().unwrap(),
        ],
        "",
    );
    assert!(!o.status.success());
    assert!(
        common::stderr(&o).contains("does not render"),
        "{}",
        common::stderr(&o)
    );
}

/// Inverse RL on MuJoCo end to end through the Python env host: an expert of a few thousand
/// steps (`train --env gym:HalfCheetah-v5`), demos recorded from it, then `up --irl` on
/// `gym:HalfCheetah-v5` with the embedded preset (its `[irl]`: the logit on (s, a), α auto;
/// only learning_starts lowered to fit CI), the reward learner SIGKILLed once. Learning bars
/// are benchmarks (scripts/irl-mujoco.sh); this checks that the stage runs, recovers and
/// reports.
#[test]
fn up_irl_on_halfcheetah_through_the_host_survives_a_reward_learner_kill() {
    let Some(py) = python("up_irl_on_halfcheetah_through_the_host_survives_a_reward_learner_kill")
    else {
        return;
    };
    let dir = TempDir::new("irl-halfcheetah");
    let expert = dir.path().join("expert");
    let o = maxent_with(&py)
        .args(["train", "--env", "gym:HalfCheetah-v5", "--steps", "2000"])
        .args(["--learning-starts", "500", "--eval-episodes", "1", "--out"])
        .arg(&expert)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", common::stderr(&o));
    let demos = dir.path().join("demos.safetensors");
    let o = maxent_with(&py)
        .args([
            "demos",
            "record",
            "--env",
            "gym:HalfCheetah-v5",
            "--checkpoint",
        ])
        .arg(&expert)
        .args(["--episodes", "2", "--out"])
        .arg(&demos)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", common::stderr(&o));
    let embedded =
        std::fs::read_to_string(repo_root().join("deploy/presets/HalfCheetah-v5.toml")).unwrap();
    assert!(embedded.contains("learning_starts = 10000"));
    let preset = dir.path().join("preset.toml");
    std::fs::write(
        &preset,
        embedded.replace("learning_starts = 10000", "learning_starts = 1000"),
    )
    .unwrap();
    let run = dir.path().join("run");
    let child = maxent_with(&py)
        .args([
            "up",
            "--env",
            "gym:HalfCheetah-v5",
            "--actors",
            "2",
            "--steps",
            "6000",
        ])
        .args(["--seed", "1", "--eval-every", "3000", "--json", "--preset"])
        .arg(&preset)
        .arg("--irl")
        .arg(&demos)
        .arg("--out")
        .arg(&run)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut up = common::Guard(child);
    let t0 = Instant::now();
    let killed = loop {
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "the reward learner never got going"
        );
        if let Some(p) = common::pid(&run, "reward") {
            let published = std::fs::metadata(run.join("reward/reward.safetensors")).is_ok();
            if published {
                assert!(Command::new("kill")
                    .args(["-KILL", &p.to_string()])
                    .status()
                    .unwrap()
                    .success());
                break p;
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    loop {
        assert!(
            t0.elapsed() < Duration::from_secs(400),
            "reward learner not restarted"
        );
        match common::pid(&run, "reward") {
            Some(p) if p != killed => break,
            _ => std::thread::sleep(Duration::from_millis(100)),
        }
    }
    let child = std::mem::replace(&mut up.0, Command::new("true").spawn().unwrap());
    let out = child.wait_with_output().unwrap();
    let err = common::stderr(&out);
    assert!(out.status.success(), "up --irl failed: {err}");
    let s = common::stdout_lines(&out).pop().expect("a summary");
    let irl = &s["irl"];
    assert_eq!(irl["reward_restarts"].as_u64(), Some(1), "{s}");
    assert_eq!(
        (irl["form"].as_str(), irl["inputs"].as_str()),
        (Some("logit"), Some("state-action")),
        "{s}"
    );
    assert_eq!(irl["ent_coef"].as_str(), Some("preset"), "{s}");
    assert!(
        irl["normalized_return"]
            .as_f64()
            .is_some_and(f64::is_finite),
        "{s}"
    );
    assert!(s["steps"].as_u64().is_some_and(|n| n >= 6000), "{s}");
    let log = std::fs::read_to_string(run.join("reward.log")).unwrap();
    assert!(log.contains("resumed the reward network"), "{log}");
}
