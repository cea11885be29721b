//! `maxent bench env`: env steps/s through the environment protocol, with 1, 2 and 4 actor
//! processes and K = 1, 8 and 32 copies per session, next to the raw `gymnasium.vector` rate of
//! the same number of plain Python processes on the same machine.
//!
//! Each "actor" is a process of its own (this binary again, in a hidden worker mode) that opens
//! the env as an actor does (for `gym:ID`, starting its own env host) and steps it with uniform
//! random actions drawn before timing; each "raw" is a Python process stepping a
//! `SyncVectorEnv` of K `gymnasium.make` copies (same-step autoreset) the same way. The
//! processes of one measurement run at once; their rates add up. Opening the env is not timed.

use anyhow::{bail, Context, Result};
use maxent_core::rng::Rng;
use std::io::Write;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct EnvBenchArgs {
    /// The env: gym:ID (the usual case), grpc://HOST:PORT/ID, or a built-in id.
    #[arg(long, default_value = "gym:HalfCheetah-v5")]
    env: String,
    /// Numbers of actor processes, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
    actors: Vec<usize>,
    /// Copies per session (K), comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,8,32")]
    envs: Vec<usize>,
    /// Seconds each process steps for.
    #[arg(long, default_value_t = 3.0)]
    seconds: f64,
    /// Skip the raw gymnasium.vector rate.
    #[arg(long)]
    no_raw: bool,
    /// One JSON line per measurement.
    #[arg(long)]
    json: bool,
    /// Internal: be one worker stepping this many copies, print its rate.
    #[arg(long, hide = true)]
    worker: Option<usize>,
}

/// One worker's count.
#[derive(serde::Serialize, serde::Deserialize)]
struct WorkerRate {
    steps: u64,
    secs: f64,
}

pub fn run(a: EnvBenchArgs) -> Result<()> {
    if let Some(k) = a.worker {
        return worker(&a.env, k, a.seconds);
    }
    if a.actors.contains(&0) || a.envs.contains(&0) || a.seconds <= 0.0 {
        bail!("--actors and --envs need counts of at least 1, --seconds a positive time");
    }
    let exe = std::env::current_exe()?;
    let python = maxent_proto::envs::python();
    let raw_id = maxent_proto::envs::env_id(&a.env);
    let flags = cpu_flags();
    for &n in &a.actors {
        for &k in &a.envs {
            let mut ours = Vec::new();
            for _ in 0..n {
                ours.push(
                    Command::new(&exe)
                        .args(["bench", "env", "--env", &a.env])
                        .args(["--worker", &k.to_string()])
                        .args(["--seconds", &a.seconds.to_string()])
                        .stdout(Stdio::piped())
                        .stderr(Stdio::inherit())
                        .spawn()?,
                );
            }
            let protocol = collect(ours, "an actor worker")?;
            let raw = if a.no_raw {
                None
            } else {
                let mut procs = Vec::new();
                for _ in 0..n {
                    procs.push(
                        Command::new(&python)
                            .args(["-c", RAW_SCRIPT, &raw_id, &k.to_string()])
                            .arg(a.seconds.to_string())
                            .stdout(Stdio::piped())
                            .stderr(Stdio::inherit())
                            .spawn()
                            .with_context(|| format!("starting {}", python.display()))?,
                    );
                }
                Some(collect(procs, "a raw gymnasium worker")?)
            };
            let line = serde_json::json!({
                "bench": "env", "env": a.env, "actors": n, "envs": k,
                "protocol_steps_per_s": protocol,
                "raw_steps_per_s": raw,
                "protocol_over_raw": raw.map(|r| protocol / r),
                "seconds": a.seconds, "cpu_flags": flags,
            });
            if a.json {
                println!("{line}");
            } else {
                println!(
                    "{} actors × K={k:<3} protocol {protocol:>9.0} steps/s   raw {}   ratio {}",
                    n,
                    raw.map_or("-".into(), |r| format!("{r:>9.0} steps/s")),
                    raw.map_or("-".into(), |r| format!("{:.2}", protocol / r)),
                );
            }
            std::io::stdout().flush()?;
        }
    }
    Ok(())
}

/// The sum of the workers' rates.
fn collect(procs: Vec<std::process::Child>, what: &str) -> Result<f64> {
    let mut total = 0.0;
    for p in procs {
        let o = p.wait_with_output()?;
        if !o.status.success() {
            bail!("{what} failed ({})", o.status);
        }
        let last = String::from_utf8_lossy(&o.stdout)
            .lines()
            .last()
            .map(str::to_string)
            .with_context(|| format!("{what} printed nothing"))?;
        let r: WorkerRate =
            serde_json::from_str(&last).with_context(|| format!("{what} printed {last:?}"))?;
        total += r.steps as f64 / r.secs.max(1e-9);
    }
    Ok(total)
}

/// Steps `k` copies of `env` with pre-drawn random actions for `seconds`; prints its rate.
fn worker(env: &str, k: usize, seconds: f64) -> Result<()> {
    let mut e = maxent_proto::envs::open_default(env, k)?;
    let space = e.action_space();
    let mut rng = Rng::seed(k as u64);
    let pool: Vec<Vec<f32>> = (0..64)
        .map(|_| (0..k).flat_map(|_| space.sample(&mut rng)).collect())
        .collect();
    let seeds: Vec<u64> = (0..k as u64).collect();
    e.reset(&seeds)?;
    // Warm-up: the first calls pay for connection set-up and caches.
    for a in pool.iter().take(10) {
        e.step(a)?;
    }
    let t0 = Instant::now();
    let window = Duration::from_secs_f64(seconds);
    let mut steps = 0u64;
    let mut i = 0;
    while t0.elapsed() < window {
        e.step(&pool[i % pool.len()])?;
        i += 1;
        steps += k as u64;
    }
    let r = WorkerRate {
        steps,
        secs: t0.elapsed().as_secs_f64(),
    };
    println!("{}", serde_json::to_string(&r)?);
    Ok(())
}

/// The CPU's SIMD flags, to quote with every rate.
fn cpu_flags() -> Vec<String> {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let flags = info
        .lines()
        .find(|l| l.starts_with("flags"))
        .unwrap_or_default();
    ["avx", "avx2", "fma", "avx512f"]
        .iter()
        .filter(|f| flags.split_whitespace().any(|x| x == **f))
        .map(|f| f.to_string())
        .collect()
}

/// The raw rate: `python -c RAW_SCRIPT ENV_ID K SECONDS`.
const RAW_SCRIPT: &str = r#"
import importlib, json, sys, time
import numpy as np
import gymnasium
from gymnasium.vector import AutoresetMode, SyncVectorEnv
env_id, k, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
if ":" in env_id:
    importlib.import_module(env_id.split(":")[0])
    env_id = env_id.split(":", 1)[1]
v = SyncVectorEnv([lambda: gymnasium.make(env_id) for _ in range(k)],
                  autoreset_mode=AutoresetMode.SAME_STEP)
v.reset(seed=list(range(k)))
v.action_space.seed(k)
pool = [v.action_space.sample() for _ in range(64)]
for a in pool[:10]:
    v.step(a)
t0 = time.perf_counter(); steps = 0; i = 0
while time.perf_counter() - t0 < seconds:
    v.step(pool[i % 64]); i += 1; steps += k
print(json.dumps({"steps": steps, "secs": time.perf_counter() - t0}))
"#;
