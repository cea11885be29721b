//! `maxent demos`: expert demonstrations from a trained policy. `record` runs episodes of a
//! checkpoint's policy and writes every transition to a `maxent-demos-v1` safetensors file (the
//! layout is documented in `maxent_core::demos`); `info` prints such a file's metadata and
//! per-episode returns.

use anyhow::{bail, Context, Result};
use maxent_core::demos::{DemoSource, Demos};
use maxent_core::rng::Rng;
use serde::Serialize;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Subcommand, Debug)]
pub enum DemosCmd {
    /// Run episodes of a trained policy and write every transition (observations, actions,
    /// next observations, rewards, terminated, truncated, episode starts) to a safetensors file.
    Record(RecordArgs),
    /// Print a demonstrations file's metadata and per-episode returns.
    Info(InfoArgs),
}

#[derive(clap::Args, Debug)]
pub struct RecordArgs {
    /// A run directory (its checkpoint.safetensors) or a checkpoint file.
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Episodes to record.
    #[arg(long)]
    pub episodes: usize,
    /// The demonstrations file to write (atomically).
    #[arg(long)]
    pub out: PathBuf,
    /// Environment id (default: the one the checkpoint's metadata names).
    #[arg(long)]
    pub env: Option<String>,
    /// Seed of the env resets (and of the action draws with --stochastic).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Sample actions from the policy instead of taking its mode.
    #[arg(long)]
    pub stochastic: bool,
    /// End with one JSON summary line on stdout instead of the text one.
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args, Debug)]
pub struct InfoArgs {
    /// A demonstrations file written by `maxent demos record`.
    pub file: PathBuf,
    /// One JSON object on stdout instead of text.
    #[arg(long)]
    pub json: bool,
}

/// The `--json` line of `record`.
#[derive(Debug, Serialize)]
pub struct RecordSummary {
    pub env: String,
    pub episodes: usize,
    pub transitions: usize,
    pub return_mean: f64,
    pub return_std: f64,
    pub terminated_episodes: usize,
    pub truncated_episodes: usize,
    pub deterministic: bool,
    pub seed: u64,
    pub checkpoint: String,
    pub updates: u64,
    pub out: String,
    pub wall_s: f64,
}

pub fn run(cmd: DemosCmd) -> Result<()> {
    match cmd {
        DemosCmd::Record(a) => record(a),
        DemosCmd::Info(a) => info(a),
    }
}

fn record(a: RecordArgs) -> Result<()> {
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let t0 = Instant::now();
    let loaded = crate::serve_cmd::load_policy(&a.checkpoint)?;
    let env_id = crate::serve_cmd::env_to_run(a.env, loaded.env, &a.checkpoint)?;
    let mut env = maxent_proto::envs::open_default(&env_id, 1)?;
    let source = DemoSource {
        checkpoint: crate::serve_cmd::checkpoint_file(&a.checkpoint)
            .display()
            .to_string(),
        updates: loaded.sac.updates(),
        deterministic: !a.stochastic,
        seed: a.seed,
    };
    let every = (a.episodes / 20).max(1);
    let n = a.episodes;
    let demos = maxent_core::demos::record(
        &loaded.sac,
        env.as_mut(),
        n,
        !a.stochastic,
        &mut Rng::seed(a.seed),
        Some(source.clone()),
        |e| {
            if (e.index + 1) % every == 0 || e.index + 1 == n {
                eprintln!(
                    "episode {}/{n}: return {:.1}, {} steps, {}",
                    e.index + 1,
                    e.ret(),
                    e.len(),
                    if e.ended_terminated() {
                        "terminated"
                    } else {
                        "truncated"
                    }
                );
            }
        },
    )
    .with_context(|| format!("recording {env_id} with {}", source.checkpoint))?;
    demos.save(&a.out)?;
    let (mean, std) = demos.return_stats();
    let terminated = demos.episodes().filter(|e| e.ended_terminated()).count();
    let summary = RecordSummary {
        env: env_id,
        episodes: demos.num_episodes(),
        transitions: demos.len(),
        return_mean: mean,
        return_std: std,
        terminated_episodes: terminated,
        truncated_episodes: demos.num_episodes() - terminated,
        deterministic: source.deterministic,
        seed: a.seed,
        checkpoint: source.checkpoint,
        updates: source.updates,
        out: a.out.display().to_string(),
        wall_s: t0.elapsed().as_secs_f64(),
    };
    if a.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        println!(
            "{}: {} episodes, {} transitions, return {:.1} ± {:.1} ({} terminated, {} truncated; \
             {} policy after {} updates); wrote {}",
            summary.env,
            summary.episodes,
            summary.transitions,
            summary.return_mean,
            summary.return_std,
            summary.terminated_episodes,
            summary.truncated_episodes,
            if summary.deterministic {
                "deterministic"
            } else {
                "stochastic"
            },
            summary.updates,
            summary.out
        );
    }
    Ok(())
}

fn info(a: InfoArgs) -> Result<()> {
    let d = Demos::load(&a.file)?;
    let mut meta: Vec<(String, String)> = d.metadata().into_iter().collect();
    meta.sort();
    let returns = d.episode_returns();
    let (mean, std) = d.return_stats();
    let lens: Vec<usize> = d.episodes().map(|e| e.len()).collect();
    let terminated: Vec<bool> = d.episodes().map(|e| e.ended_terminated()).collect();
    if a.json {
        let v = serde_json::json!({
            "file": a.file.display().to_string(),
            "metadata": meta.iter().cloned().collect::<std::collections::BTreeMap<_, _>>(),
            "obs_dim": d.obs_dim,
            "act_dim": d.act_dim,
            "episodes": d.num_episodes(),
            "transitions": d.len(),
            "return_mean": mean,
            "return_std": std,
            "episode_returns": returns,
            "episode_lengths": lens,
            "episode_terminated": terminated,
        });
        println!("{v}");
        return Ok(());
    }
    println!("{}", a.file.display());
    for (k, v) in &meta {
        println!("  {k}: {v}");
    }
    println!(
        "  {} episodes, {} transitions, obs_dim {}, act_dim {}, return {:.1} ± {:.1}",
        d.num_episodes(),
        d.len(),
        d.obs_dim,
        d.act_dim,
        mean,
        std
    );
    for (k, ((r, len), t)) in returns.iter().zip(&lens).zip(&terminated).enumerate() {
        println!(
            "  episode {k}: return {r:.2}, {len} steps, {}",
            if *t { "terminated" } else { "truncated" }
        );
    }
    Ok(())
}
