//! `maxent eval`: a checkpoint's deterministic policy on any env (built in, `gym:ID` or
//! `grpc://`), as rl-zoo's `enjoy.py` evaluates a saved agent: N episodes, copy i reset from
//! seed `--seed + i`, stepped together; per-episode returns and lengths, then a summary line.

use anyhow::{bail, Context, Result};
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// A run directory (its checkpoint.safetensors) or a checkpoint file.
    #[arg(long)]
    checkpoint: PathBuf,
    /// The env to evaluate on (default: the one the checkpoint was trained on).
    #[arg(long)]
    env: Option<String>,
    /// Episodes (one per copy of the env, stepped together).
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Seed of the first episode's reset; episode i uses seed + i.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print one JSON line (the summary) instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(a: EvalArgs) -> Result<()> {
    if a.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let loaded = crate::serve_cmd::load_policy(&a.checkpoint)?;
    let env = match (a.env, loaded.env) {
        (Some(e), _) | (None, Some(e)) => e,
        (None, None) => bail!(
            "{} names no env in its metadata: pass --env ID",
            a.checkpoint.display()
        ),
    };
    let mut evaluator = maxent_learner::Evaluator::new(&env, a.episodes);
    let (obs, act) = evaluator.spaces()?;
    if obs.flat_dim() != loaded.sac.obs_dim() || act.flat_dim() != loaded.sac.act_dim() {
        bail!(
            "the policy takes {} observation values and gives {} action values, but {env} has \
             {} and {}",
            loaded.sac.obs_dim(),
            loaded.sac.act_dim(),
            obs.flat_dim(),
            act.flat_dim()
        );
    }
    let r = evaluator
        .evaluate(&loaded.sac, a.seed)
        .with_context(|| format!("evaluating on {env}"))?;
    let summary = serde_json::json!({
        "env": env, "checkpoint": a.checkpoint.display().to_string(),
        "updates": loaded.sac.updates(), "episodes": r.returns.len(), "seed": a.seed,
        "return_mean": r.mean, "return_std": r.std, "length_mean": r.mean_length,
        "returns": r.returns, "lengths": r.lengths,
    });
    if a.json {
        println!("{summary}");
    } else {
        for (i, (ret, len)) in r.returns.iter().zip(&r.lengths).enumerate() {
            println!(
                "episode {i} (seed {}): return {ret:.1}, {len} steps",
                a.seed + i as u64
            );
        }
        println!(
            "{env}: {} episodes, return {:.1} ± {:.1}, length {:.0} (deterministic policy after {} updates)",
            r.returns.len(),
            r.mean,
            r.std,
            r.mean_length,
            loaded.sac.updates()
        );
    }
    Ok(())
}
