//! `maxent env step`: one JSON action per stdin line in, one JSON object per step out.

use anyhow::{bail, Context, Result};
use maxent_core::env;
use maxent_core::rng::Rng;
use std::io::{BufRead, Write};

#[derive(clap::Subcommand, Debug)]
pub enum EnvCmd {
    /// Reset, then read one action per line (JSON: `0.5`, `[0.5]` or `1` for discrete) and print
    /// `{"obs":[..],"reward":..,"terminated":..,"truncated":..}` per step. The first line printed
    /// is the reset observation, `{"obs":[..]}`. After an episode ends the env is reset again and the
    /// new start is printed as `{"obs":[..],"reset":true}`.
    Step(StepArgs),
    /// List the built-in environments with their spaces and time limits, one JSON line each.
    List,
}

#[derive(clap::Args, Debug)]
pub struct StepArgs {
    /// Gymnasium id (Pendulum-v1, MountainCarContinuous-v0, CartPole-v1).
    #[arg(long)]
    env: String,
    /// Seed for the reset distribution.
    #[arg(long, conflicts_with = "state")]
    seed: Option<u64>,
    /// Start from this physical state instead, comma-separated (Pendulum-v1: theta,theta_dot;
    /// CartPole-v1: x,x_dot,theta,theta_dot; MountainCarContinuous-v0: position,velocity).
    #[arg(long, allow_hyphen_values = true)]
    state: Option<String>,
}

pub fn run(cmd: EnvCmd) -> Result<()> {
    match cmd {
        EnvCmd::Step(a) => step(a),
        EnvCmd::List => {
            for id in env::KNOWN_ENVS {
                let e = env::make(id)?;
                let line = serde_json::json!({
                    "id": id,
                    "observation_space": e.observation_space(),
                    "action_space": e.action_space(),
                    "max_episode_steps": e.max_episode_steps(),
                    "state": e.state_names(),
                });
                println!("{line}");
            }
            Ok(())
        }
    }
}

fn parse_action(line: &str) -> Result<Vec<f32>> {
    let v: serde_json::Value =
        serde_json::from_str(line).with_context(|| format!("action {line:?} is not JSON"))?;
    let nums = match &v {
        serde_json::Value::Number(n) => vec![n.as_f64()],
        serde_json::Value::Array(xs) => xs.iter().map(|x| x.as_f64()).collect(),
        _ => vec![None],
    };
    nums.into_iter()
        .map(|x| x.map(|x| x as f32))
        .collect::<Option<Vec<f32>>>()
        .with_context(|| format!("action {line:?} must be a number or an array of numbers"))
}

fn step(a: StepArgs) -> Result<()> {
    let mut e = env::make(&a.env)?;
    let mut rng = Rng::seed(a.seed.unwrap_or(0));
    let obs = match &a.state {
        Some(s) => {
            let state = s
                .split(',')
                .map(|x| x.trim().parse::<f64>())
                .collect::<Result<Vec<_>, _>>()
                .with_context(|| format!("--state {s:?} must be comma-separated numbers"))?;
            e.reset_to(&state)?
        }
        None => e.reset(&mut rng),
    };
    let out = std::io::stdout();
    let mut out = out.lock();
    writeln!(out, "{}", serde_json::json!({ "obs": obs }))?;
    for (n, line) in std::io::stdin().lock().lines().enumerate() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let action = parse_action(line.trim()).with_context(|| format!("stdin line {}", n + 1))?;
        let s = match e.step(&action) {
            Ok(s) => s,
            Err(err) => bail!("stdin line {}: {err}", n + 1),
        };
        writeln!(
            out,
            "{}",
            serde_json::json!({
                "obs": s.obs, "reward": s.reward, "terminated": s.terminated, "truncated": s.truncated
            })
        )?;
        if s.terminated || s.truncated {
            let obs = e.reset(&mut rng);
            writeln!(out, "{}", serde_json::json!({ "obs": obs, "reset": true }))?;
        }
    }
    Ok(())
}
