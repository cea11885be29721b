//! `maxent bench cluster`: what the cluster's plumbing delivers on this host, with real
//! processes.
//!
//! 1. Collection: env steps per second that 1, 2, 4, 8 actor processes ship into a replay
//!    process over shm, each acting with a broadcast policy (batched inference, one env per
//!    actor, 64 transitions per insert, replay's log group-committed with fsync). No learner
//!    and no rate limiter: this is the collection ceiling, not a training speed.
//! 2. Weight broadcast: with the largest actor count running, the bench publishes policy
//!    versions (the real safetensors blob of the env's policy) every `--interval-ms`; each
//!    actor logs the CLOCK_MONOTONIC time at which it had loaded each version into its network
//!    (`--weights-log`). Latency = the last actor's load time − the time just before publish,
//!    over shm (iceoryx2) and over gRPC (the learner's PolicyService stream).

use crate::bench::{free_port, percentile};
use anyhow::{bail, Context, Result};
use candle_core::Device;
use maxent_core::rng::Rng;
use maxent_core::sac::Sac;
use maxent_proto::client::ReplayClient;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct ClusterBenchArgs {
    /// Print one JSON line per measurement.
    #[arg(long)]
    json: bool,
    #[arg(long, default_value = "Pendulum-v1")]
    env: String,
    /// Actor counts for the collection measurement; the largest also runs the broadcast one.
    #[arg(long, value_delimiter = ',', default_values_t = [1, 2, 4, 8])]
    actors: Vec<usize>,
    /// Seconds per collection window.
    #[arg(long, default_value_t = 10.0)]
    window: f64,
    /// Policy versions published per transport for the broadcast latency.
    #[arg(long, default_value_t = 200)]
    versions: u64,
    /// Milliseconds between published versions.
    #[arg(long, default_value_t = 50)]
    interval_ms: u64,
}

/// Removes the bench's scratch directory however the bench ends.
struct RemoveOnDrop(PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

struct Kids(Vec<Child>);

impl Drop for Kids {
    fn drop(&mut self) {
        for c in &mut self.0 {
            maxent_proto::stop::terminate(c.id());
        }
        for c in &mut self.0 {
            let t0 = Instant::now();
            while matches!(c.try_wait(), Ok(None)) && t0.elapsed() < Duration::from_secs(2) {
                std::thread::sleep(Duration::from_millis(10));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// `VERSION NS` lines an actor wrote.
fn read_log(path: &Path) -> HashMap<u64, u64> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| {
            let mut it = l.split_whitespace();
            Some((it.next()?.parse().ok()?, it.next()?.parse().ok()?))
        })
        .collect()
}

struct Setup {
    exe: PathBuf,
    dir: PathBuf,
    env: String,
    replay_shm: String,
}

impl Setup {
    fn actors(&self, n: usize, weights: &str, tag: &str) -> Result<(Kids, Vec<PathBuf>)> {
        let mut kids = Kids(Vec::new());
        let mut logs = Vec::new();
        for i in 0..n {
            let log = self.dir.join(format!("weights-{tag}-{n}-{i}.log"));
            let _ = std::fs::remove_file(&log);
            kids.0.push(
                std::process::Command::new(&self.exe)
                    .args(["actor", "--replay", &format!("shm://{}", self.replay_shm)])
                    .args(["--weights", weights, "--env", &self.env])
                    .args(["--actor-id", &i.to_string(), "--seed", "0"])
                    .arg("--weights-log")
                    .arg(&log)
                    .stdout(Stdio::null())
                    .stderr(Stdio::null())
                    .spawn()
                    .context("starting an actor")?,
            );
            logs.push(log);
        }
        Ok((kids, logs))
    }
}

/// Publishes through either transport.
enum Publisher {
    Shm(Box<maxent_proto::weights::WeightPublisher>),
    Grpc(maxent_learner::server::LearnerHandle),
}

impl Publisher {
    fn publish(&mut self, version: u64, bytes: &[u8]) -> Result<()> {
        match self {
            Publisher::Shm(p) => p.publish(version, bytes)?,
            Publisher::Grpc(h) => h.publish(version, bytes.to_vec())?,
        }
        Ok(())
    }
}

/// Publishes increasing versions until every actor's log shows one (at most 30 s).
fn wait_for_policy(
    p: &mut Publisher,
    version: &mut u64,
    bytes: &[u8],
    logs: &[PathBuf],
) -> Result<()> {
    let t0 = Instant::now();
    loop {
        *version += 1;
        p.publish(*version, bytes)?;
        std::thread::sleep(Duration::from_millis(200));
        if logs.iter().all(|l| !read_log(l).is_empty()) {
            return Ok(());
        }
        if t0.elapsed() > Duration::from_secs(30) {
            bail!("actors did not get a policy within 30 s");
        }
    }
}

pub fn run(a: ClusterBenchArgs) -> Result<()> {
    if a.actors.is_empty() || a.actors.contains(&0) {
        bail!("--actors needs counts of at least 1");
    }
    let exe = std::env::current_exe()?;
    let dir = std::env::temp_dir().join(format!("maxent-bench-cluster-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let _cleanup = RemoveOnDrop(dir.clone());
    let env = maxent_proto::envs::open_default(&a.env, 1)?;
    let cfg = maxent_learner::preset::sac_for(&a.env).map_err(anyhow::Error::msg)?;
    let sac = Sac::new(
        cfg,
        &env.observation_space(),
        &env.action_space(),
        &mut Rng::seed(0),
        &Device::Cpu,
    )?;
    let bytes = sac.policy_bytes()?;
    let tag = format!("bc-{}", std::process::id());
    let setup = Setup {
        exe: exe.clone(),
        dir: dir.clone(),
        env: a.env.clone(),
        replay_shm: format!("{tag}-replay"),
    };
    let port = free_port()?;
    let _replay = Kids(vec![std::process::Command::new(&exe)
        .args([
            "replay",
            "--env",
            &a.env,
            "--listen",
            &format!("127.0.0.1:{port}"),
        ])
        .args([
            "--shm",
            &setup.replay_shm,
            "--snapshot-every",
            "0",
            "--data-dir",
        ])
        .arg(dir.join("replay"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()?]);
    let mut info = ReplayClient::connect(&format!("http://127.0.0.1:{port}"))?;
    let t0 = Instant::now();
    while info.info(Duration::from_millis(300)).is_err() {
        if t0.elapsed() > Duration::from_secs(20) {
            bail!("replay did not start");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let inserted = |info: &mut ReplayClient| -> Result<u64> {
        Ok(info.info(Duration::from_secs(2))?.tables[0].inserted)
    };
    let weights_shm = format!("{tag}-weights");
    let mut shm = Publisher::Shm(Box::new(maxent_proto::weights::WeightPublisher::bind(
        &weights_shm,
    )?));
    let mut shm_version = 0u64;
    let max_n = *a.actors.iter().max().unwrap();

    // 1. Collection with N actors.
    for &n in &a.actors {
        let (kids, logs) = setup.actors(n, &format!("shm://{weights_shm}"), "collect")?;
        wait_for_policy(&mut shm, &mut shm_version, &bytes, &logs)?;
        let (i0, w0) = (inserted(&mut info)?, Instant::now());
        std::thread::sleep(Duration::from_secs_f64(a.window));
        let (i1, w) = (inserted(&mut info)?, w0.elapsed().as_secs_f64());
        drop(kids);
        let rate = (i1 - i0) as f64 / w;
        let line = serde_json::json!({
            "bench": "cluster_collect", "env": a.env, "actors": n, "env_steps_per_s": rate,
            "per_actor": rate / n as f64, "window_s": w,
        });
        if a.json {
            println!("{line}");
        } else {
            println!(
                "collect  {n} actors: {rate:>9.0} env steps/s ({:.0} per actor)",
                rate / n as f64
            );
        }
    }

    // 2. Broadcast latency with the largest fleet, over each transport.
    let spec = maxent_proto::weights_grpc::policy_spec(
        &a.env,
        &env.observation_space(),
        &env.action_space(),
    );
    let handle = maxent_learner::server::LearnerServer::start("127.0.0.1:0".parse()?, spec)?;
    let grpc_url = handle.url();
    let mut grpc = Publisher::Grpc(handle);
    let mut grpc_version = 0u64;
    for (name, publisher, version, url) in [
        (
            "shm",
            &mut shm,
            &mut shm_version,
            format!("shm://{weights_shm}"),
        ),
        ("grpc", &mut grpc, &mut grpc_version, grpc_url),
    ] {
        let (kids, logs) = setup.actors(max_n, &url, name)?;
        wait_for_policy(publisher, version, &bytes, &logs)?;
        let mut published: Vec<(u64, u64)> = Vec::new();
        for _ in 0..a.versions {
            *version += 1;
            let t = maxent_actor::process::monotonic_ns();
            publisher.publish(*version, &bytes)?;
            published.push((*version, t));
            std::thread::sleep(Duration::from_millis(a.interval_ms));
        }
        std::thread::sleep(Duration::from_secs(1));
        drop(kids);
        let applied: Vec<HashMap<u64, u64>> = logs.iter().map(|l| read_log(l)).collect();
        let mut all = Vec::new();
        let mut each = Vec::new();
        for &(v, t) in &published {
            let times: Vec<u64> = applied.iter().filter_map(|m| m.get(&v).copied()).collect();
            each.extend(times.iter().map(|&x| x.saturating_sub(t) as f64 / 1e6));
            if times.len() == applied.len() {
                all.push(times.iter().max().unwrap().saturating_sub(t) as f64 / 1e6);
            }
        }
        all.sort_by(f64::total_cmp);
        each.sort_by(f64::total_cmp);
        let line = serde_json::json!({
            "bench": "weight_broadcast", "transport": name, "actors": max_n,
            "versions": a.versions, "interval_ms": a.interval_ms, "policy_bytes": bytes.len(),
            "applied_by_all": all.len(),
            "all_p50_ms": percentile(&all, 0.5), "all_p99_ms": percentile(&all, 0.99),
            "all_max_ms": all.last().copied().unwrap_or(f64::NAN),
            "each_p50_ms": percentile(&each, 0.5), "each_p99_ms": percentile(&each, 0.99),
        });
        if a.json {
            println!("{line}");
        } else {
            println!(
                "broadcast {name:>4} to {max_n} actors: all applied p50 {:.2} ms, p99 {:.2} ms ({} of {} versions reached all)",
                percentile(&all, 0.5),
                percentile(&all, 0.99),
                all.len(),
                a.versions
            );
        }
    }
    Ok(())
}
