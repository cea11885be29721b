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
    /// A built-in Gymnasium id (Pendulum-v1, MountainCarContinuous-v0, CartPole-v1), gym:ID for
    /// any Gymnasium id (a Python env host started here, see --python), or an env on a host
    /// that runs: grpc://HOST:PORT/ENV_ID. A remote env resets with --seed as
    /// `gymnasium.make(ID).reset(seed=N)` does.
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

/// What one step printed: the true next observation, reward, flags, and the next episode's
/// start when this one ended.
struct Stepped {
    obs: Vec<f32>,
    reward: f32,
    terminated: bool,
    truncated: bool,
    reset: Option<Vec<f32>>,
}

/// Prints the reset observation, then reads actions from stdin and prints one line per step
/// (and one per new episode start).
fn drive(first: Vec<f32>, mut step: impl FnMut(&[f32]) -> Result<Stepped>) -> Result<()> {
    let out = std::io::stdout();
    let mut out = out.lock();
    writeln!(out, "{}", serde_json::json!({ "obs": first }))?;
    for (n, line) in std::io::stdin().lock().lines().enumerate() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let action = parse_action(line.trim()).with_context(|| format!("stdin line {}", n + 1))?;
        let s = step(&action).with_context(|| format!("stdin line {}", n + 1))?;
        writeln!(
            out,
            "{}",
            serde_json::json!({
                "obs": s.obs, "reward": s.reward, "terminated": s.terminated, "truncated": s.truncated
            })
        )?;
        if let Some(obs) = s.reset {
            writeln!(out, "{}", serde_json::json!({ "obs": obs, "reset": true }))?;
        }
    }
    Ok(())
}

fn step(a: StepArgs) -> Result<()> {
    if let Some(state) = &a.state {
        return step_from_state(&a.env, state);
    }
    // Built in or remote alike: one copy, reset from --seed; after an episode ends, the step line
    // shows its final observation and the next line the new start.
    let seed = a.seed.unwrap_or(0);
    let mut e = maxent_proto::envs::open_default(&a.env, 1)?;
    let obs = e.reset(&[seed])?;
    drive(obs, |action| {
        let s = e.step(action)?;
        Ok(Stepped {
            reward: s.rewards[0],
            terminated: s.terminated[0],
            truncated: s.truncated[0],
            reset: s.done(0).then(|| s.obs.clone()),
            obs: s.next_obs,
        })
    })
}

/// A built-in env started from a physical state; later episodes reset from seed 0's stream.
fn step_from_state(id: &str, state: &str) -> Result<()> {
    let mut e = match env::make(id) {
        Ok(e) => e,
        Err(_) => bail!("--state is for the built-in environments; {id} is not one"),
    };
    let mut rng = Rng::seed(0);
    let values = state
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<Vec<_>, _>>()
        .with_context(|| format!("--state {state:?} must be comma-separated numbers"))?;
    let obs = e.reset_to(&values)?;
    drive(obs, |action| {
        let s = e.step(action)?;
        let done = s.terminated || s.truncated;
        Ok(Stepped {
            obs: s.obs,
            reward: s.reward,
            terminated: s.terminated,
            truncated: s.truncated,
            reset: done.then(|| e.reset(&mut rng)),
        })
    })
}
