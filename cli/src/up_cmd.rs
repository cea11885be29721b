//! `maxent up`: the cluster on one host — a replay service, a learner and N actors as separate
//! processes of this binary on shared memory — with a progress line, restarts of crashed
//! actors, a clean stop on Ctrl-C, and the learner's summary at the end.
//!
//! First version: the learner is not restarted (it cannot resume from its checkpoint yet), and
//! the run directory holds each process's own output (replay data, learner metrics and
//! checkpoint).

use anyhow::{bail, Context, Result};
use maxent_proto::client::ReplayClient;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct UpArgs {
    /// Gymnasium id of the environment.
    #[arg(long, default_value = "Pendulum-v1")]
    pub env: String,
    /// Actor processes.
    #[arg(long, default_value_t = 4)]
    pub actors: usize,
    /// Env steps to train for (default: the preset's).
    #[arg(long)]
    pub steps: Option<u64>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Run directory (default: runs/up-ENV-sSEED-UNIXTIME).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// End with one JSON summary line on stdout (the same keys as `maxent train`).
    #[arg(long)]
    pub json: bool,
}

struct Cluster {
    children: Vec<(String, Child)>,
}

impl Drop for Cluster {
    fn drop(&mut self) {
        for (_, c) in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn free_port() -> Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

pub fn run(a: UpArgs) -> Result<()> {
    let t0 = Instant::now();
    let exe = std::env::current_exe().context("locating the maxent binary")?;
    let preset = maxent_learner::preset::embedded(&a.env)
        .transpose()
        .map_err(anyhow::Error::msg)?;
    maxent_core::env::make(&a.env)?;
    let (steps, sac) = match preset {
        Some(p) => (a.steps.unwrap_or(p.steps), p.sac),
        None => (a.steps.unwrap_or(100_000), Default::default()),
    };
    if a.actors == 0 || steps == 0 {
        bail!("--actors and --steps must be at least 1");
    }
    let starts = sac.learning_starts.max(1) as u64;
    if steps <= starts {
        bail!("--steps must exceed the preset's learning_starts ({starts})");
    }
    let dir = a
        .out
        .clone()
        .unwrap_or_else(|| maxent_learner::run_dir::default_path("up", &a.env, a.seed));
    std::fs::create_dir_all(&dir)?;
    let tag = format!("up-{}", std::process::id());
    let (replay_shm, weights) = (format!("{tag}-replay"), format!("{tag}-weights"));
    let port = free_port()?;
    let log = |name: &str| -> Result<Stdio> {
        Ok(std::fs::File::create(dir.join(format!("{name}.log")))?.into())
    };
    let mut cluster = Cluster {
        children: Vec::new(),
    };
    // One update (batch_size samples) per env step once learning starts, as `maxent train`.
    let spi = sac.batch_size.to_string();
    let replay = Command::new(&exe)
        .args([
            "replay",
            "--env",
            &a.env,
            "--listen",
            &format!("127.0.0.1:{port}"),
        ])
        .args(["--shm", &replay_shm, "--min-size", &starts.to_string()])
        .args(["--samples-per-insert", &spi, "--data-dir"])
        .arg(dir.join("replay"))
        .stdout(Stdio::null())
        .stderr(log("replay")?)
        .spawn()?;
    cluster.children.push(("replay".into(), replay));
    let mut info = ReplayClient::connect(&format!("http://127.0.0.1:{port}"))?;
    while info.info(Duration::from_millis(300)).is_err() {
        if t0.elapsed() > Duration::from_secs(30) {
            bail!(
                "replay did not start; see {}",
                dir.join("replay.log").display()
            );
        }
        std::thread::sleep(Duration::from_millis(30));
    }
    let updates = steps - starts;
    let mut learner = Command::new(&exe)
        .args([
            "learner",
            "--replay",
            &format!("shm://{replay_shm}"),
            "--weights",
            &weights,
        ])
        .args(["--env", &a.env, "--updates", &updates.to_string(), "--json"])
        .args(["--seed", &a.seed.to_string(), "--out"])
        .arg(dir.join("learner"))
        .stdout(Stdio::piped())
        .stderr(log("learner")?)
        .spawn()?;
    let actor_cmd = |i: usize| -> Result<Child> {
        Ok(Command::new(&exe)
            .args([
                "actor",
                "--replay",
                &format!("shm://{replay_shm}"),
                "--weights",
                &weights,
            ])
            .args([
                "--env",
                &a.env,
                "--actor-id",
                &i.to_string(),
                "--seed",
                &a.seed.to_string(),
            ])
            .args(["--ship-every", "1"])
            .stdout(Stdio::null())
            .stderr(log(&format!("actor{i}"))?)
            .spawn()?)
    };
    for i in 0..a.actors {
        cluster.children.push((format!("actor{i}"), actor_cmd(i)?));
    }
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build();
            if let Ok(rt) = rt {
                rt.block_on(async {
                    let _ = tokio::signal::ctrl_c().await;
                });
                stop.store(true, Ordering::Relaxed);
            }
        });
    }
    let mut restarts = 0u64;
    let mut last = Instant::now();
    let status = loop {
        if stop.load(Ordering::Relaxed) {
            let _ = learner.kill();
            bail!("interrupted; partial results in {}", dir.display());
        }
        if let Some(s) = learner.try_wait()? {
            break s;
        }
        // Supervise the actors: restart one that died.
        for (i, (name, c)) in cluster.children.iter_mut().enumerate().skip(1) {
            if let Some(s) = c.try_wait()? {
                tracing::warn!(%name, %s, "actor exited; restarting");
                *c = actor_cmd(i - 1)?;
                restarts += 1;
            }
        }
        if last.elapsed() >= Duration::from_secs(2) {
            last = Instant::now();
            if let Ok(i) = info.info(Duration::from_secs(1)) {
                let t = &i.tables[0];
                eprintln!(
                    "[{:>6.1}s] env steps {}/{} | updates {}/{} | actors {} (restarts {restarts})",
                    t0.elapsed().as_secs_f64(),
                    t.inserted,
                    steps,
                    t.sampled / sac.batch_size as u64,
                    updates,
                    a.actors
                );
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let mut out = String::new();
    if let Some(mut o) = learner.stdout.take() {
        use std::io::Read;
        o.read_to_string(&mut out)?;
    }
    if !status.success() {
        bail!(
            "learner failed ({status}); see {}",
            dir.join("learner.log").display()
        );
    }
    let inserted = info.info(Duration::from_secs(2))?.tables[0].inserted;
    drop(cluster);
    let learner: serde_json::Value =
        serde_json::from_str(out.lines().last().unwrap_or("{}")).context("learner summary")?;
    let summary = serde_json::json!({
        "env": a.env, "steps": inserted, "seed": a.seed,
        "eval_return_mean": learner["eval_return_mean"], "eval_return_std": learner["eval_return_std"],
        "updates_per_s": learner["updates_per_s"], "wall_s": t0.elapsed().as_secs_f64(),
        "updates": learner["updates"], "actors": a.actors, "actor_restarts": restarts,
        "run_dir": dir.display().to_string(),
    });
    if a.json {
        println!("{summary}");
    } else {
        println!(
            "{}: eval return {} after {inserted} env steps with {} actors; run dir {}",
            a.env,
            learner["eval_return_mean"],
            a.actors,
            dir.display()
        );
    }
    Ok(())
}
