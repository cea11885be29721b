//! `maxent learner`: samples batches from the replay service, runs SAC updates, broadcasts the
//! policy to actors every K updates with a rising version, and ends with an evaluation and a
//! checkpoint. The replay's rate limiter (samples per insert) keeps updates per env step fixed
//! however many actors run.

use anyhow::{Context, Result};
use candle_core::Device;
use maxent_core::rng::Rng;
use maxent_core::sac::{checkpoint, Sac};
use maxent_learner::{evaluate, preset, run_dir, RunDir};
use maxent_proto::client::ReplayClient;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct LearnerArgs {
    /// Replay service URL: shm://NAME or http://HOST:PORT.
    #[arg(long)]
    pub replay: String,
    /// Replay table to sample from.
    #[arg(long, default_value = "replay")]
    pub table: String,
    /// Shm name to broadcast policy weights on (actors pass the same to --weights).
    #[arg(long)]
    pub weights: Option<String>,
    /// Gymnasium id (sizes the networks; evaluation runs on it).
    #[arg(long, default_value = "Pendulum-v1")]
    pub env: String,
    /// Stop after this many updates.
    #[arg(long, default_value_t = 20_000)]
    pub updates: u64,
    /// Updates between weight broadcasts.
    #[arg(long, default_value_t = 50)]
    pub publish_every: u64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Run directory for metrics and the checkpoint.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Deterministic evaluation episodes at the end.
    #[arg(long, default_value_t = 10)]
    pub eval_episodes: usize,
    /// End with one JSON summary line.
    #[arg(long)]
    pub json: bool,
}

pub fn run(a: LearnerArgs) -> Result<()> {
    let t0 = Instant::now();
    let env = maxent_core::env::make(&a.env)?;
    let cfg = preset::sac_for(&a.env).map_err(anyhow::Error::msg)?;
    let batch = cfg.batch_size;
    let mut rng = Rng::seed(a.seed);
    let mut sac = Sac::new(
        cfg,
        &env.observation_space(),
        &env.action_space(),
        &mut rng.fork(2),
        &Device::Cpu,
    )?;
    let dir = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/learner-{}-s{}", a.env, a.seed)));
    let mut run = RunDir::open(&dir).with_context(|| format!("run dir {}", dir.display()))?;
    let mut client = ReplayClient::connect(&a.replay)?;
    let mut publisher = match &a.weights {
        Some(name) => Some(maxent_proto::weights::WeightPublisher::bind(name)?),
        None => None,
    };
    let mut update_time = 0.0;
    let mut last_report = Instant::now();
    while sac.updates() < a.updates {
        let s = match client.sample(&a.table, batch, Duration::from_secs(1)) {
            Ok(s) => s,
            Err(e) => {
                // Waiting for data (rate limiter) or for a restarting replay service.
                tracing::debug!("sample: {e}");
                continue;
            }
        };
        let tu = Instant::now();
        let stats = sac.update(&s.batch, &mut rng)?;
        update_time += tu.elapsed().as_secs_f64();
        if let Some(p) = publisher.as_mut() {
            // Versions 1, 1 + K, 1 + 2K, …: actors get a policy after the first update.
            if (sac.updates() - 1) % a.publish_every.max(1) == 0 {
                p.publish(sac.updates(), &sac.policy_bytes()?)?;
            }
        }
        if last_report.elapsed() >= Duration::from_secs(2) {
            last_report = Instant::now();
            let lag = s
                .batch
                .policy_version
                .iter()
                .map(|&v| sac.updates().saturating_sub(v) as f64)
                .sum::<f64>()
                / s.batch.len() as f64;
            run.log(&serde_json::json!({
                "kind": "learner", "updates": sac.updates(), "critic_loss": stats.critic_loss,
                "actor_loss": stats.actor_loss, "alpha": stats.alpha,
                "updates_per_s": sac.updates() as f64 / update_time.max(1e-9),
                "policy_lag_mean": lag, "wall_s": t0.elapsed().as_secs_f64(),
            }))?;
            tracing::info!(
                updates = sac.updates(),
                alpha = stats.alpha,
                policy_lag = lag,
                "learner"
            );
        }
    }
    let mut meta = sac.metadata();
    meta.insert("env".into(), a.env.clone());
    checkpoint::save(&run.file(run_dir::CHECKPOINT), sac.named_tensors()?, meta)?;
    let r = evaluate(
        &sac,
        &a.env,
        a.eval_episodes,
        a.seed.wrapping_add(1_000_003),
    )?;
    let summary = serde_json::json!({
        "env": a.env, "updates": sac.updates(), "seed": a.seed,
        "eval_return_mean": r.mean, "eval_return_std": r.std,
        "updates_per_s": sac.updates() as f64 / update_time.max(1e-9),
        "wall_s": t0.elapsed().as_secs_f64(), "run_dir": dir.display().to_string(),
    });
    run.log(&summary)?;
    if a.json {
        println!("{summary}");
    } else {
        println!(
            "{}: eval {:.1} ± {:.1} after {} updates",
            a.env,
            r.mean,
            r.std,
            sac.updates()
        );
    }
    Ok(())
}
