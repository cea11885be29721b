//! The reward learner of inverse RL (`maxent reward`). It trains an AIRL-style discriminator
//! (`maxent_core::irl::adversarial`) on expert demonstrations against the agent's transitions
//! sampled from the replay service, and publishes the reward network `f(s,a)` with a rising
//! version (shm and/or a gRPC weight stream) for the SAC learner, which relabels every batch
//! with it (`maxent learner --reward URL`).
//!
//! Pacing: one discriminator step per `--steps-per-update` env steps inserted into replay, so
//! its share of the replay's rate limiter is fixed (`maxent up --irl` adds it to the table's
//! samples per insert). With `--policy URL` the discriminator is AIRL's structured one,
//! `g = f − log π(a|s)` with the learner's current policy (the steps before its first
//! version use `g = f`); without, the plain logit `g = f`.
//!
//! `--out DIR` holds `reward.safetensors` (the network, written at every publish and at the
//! end; a restart resumes from it and its version) and `metrics.jsonl`.

use crate::publish::{Outlets, PublishError};
use crate::run_dir::RunDir;
use crate::server::{state, LearnerServer, ServerError, ServerOptions};
use maxent_core::demos::{Demos, DemosError};
use maxent_core::irl::adversarial::{
    normalization, Discriminator, DiscriminatorConfig, RewardError, RewardNet, Samples,
};
use maxent_core::rng::Rng;
use maxent_core::sac::{Sac, SacError};
use maxent_proto::client::ReplayClient;
use maxent_proto::metrics::Metrics;
use maxent_proto::stop::Stop;
use maxent_proto::weights::{WeightSource, WeightSourceError};
use serde::Serialize;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// The file in `--out` that holds the latest reward network.
pub const REWARD_FILE: &str = "reward.safetensors";

/// The file in `--out` that holds the shaping potential h(s) (with `--shaping`).
pub const SHAPING_FILE: &str = "shaping.safetensors";

/// Every knob of the reward learner, with its default.
#[derive(clap::Args, Clone, Debug, Serialize)]
pub struct RewardConfig {
    /// Expert demonstrations (`maxent demos record`); their env sizes the network.
    #[arg(long)]
    pub demos: PathBuf,
    /// Replay service with the agent's transitions: http://HOST:PORT or shm://NAME.
    #[arg(long)]
    pub replay: String,
    /// Replay table to sample from.
    #[arg(long, default_value = "replay")]
    pub table: String,
    /// Shm name to publish the reward network on (the learner's --reward shm://NAME).
    #[arg(long)]
    pub publish: Option<String>,
    /// Serve the reward network as a gRPC weight stream on this address (the learner's
    /// --reward http://HOST:PORT); Info reports the discriminator's progress.
    #[arg(long)]
    pub listen: Option<SocketAddr>,
    /// The learner's policy (shm://NAME or http://HOST:PORT): AIRL's structured
    /// discriminator, logit f − log π. Without it, the plain logit f.
    #[arg(long)]
    pub policy: Option<String>,
    /// Env steps inserted into replay per discriminator step.
    #[arg(long, default_value_t = 4)]
    pub steps_per_update: u64,
    /// A recency window: agent transitions are drawn from the newest N in replay only, so
    /// the discriminator scores what the current policy does (0: the whole history).
    #[arg(long, default_value_t = 0)]
    pub recent: u64,
    /// Agent transitions per step (as many expert ones are drawn from the demos).
    #[arg(long, default_value_t = 256)]
    pub batch: usize,
    /// Transitions replay must have received before the first step. Default: the table's
    /// min size to sample. Not more: past it, the rate limiter holds inserts until someone
    /// samples, and the learner waits for the first reward network.
    #[arg(long)]
    pub min_steps: Option<u64>,
    /// Discriminator steps between publishes.
    #[arg(long, default_value_t = 10)]
    pub publish_every: u64,
    /// Adam learning rate.
    #[arg(long, default_value_t = 3e-4)]
    pub lr: f64,
    /// Decoupled weight decay.
    #[arg(long, default_value_t = 1e-3)]
    pub weight_decay: f64,
    /// Hidden layer widths, comma-separated.
    #[arg(long, default_value = "64,64", value_delimiter = ',')]
    pub hidden: Vec<usize>,
    /// What the reward sees: `state` (f(s), AIRL's state-only reward: the agent's action noise
    /// is not penalized as non-expert) or `state-action` (f(s, a)).
    #[arg(long, default_value = "state", value_parser = ["state", "state-action"])]
    pub inputs: String,
    /// AIRL's shaping term: the logit becomes f(s) + γ·h(s′) − h(s) (− log π), with a second
    /// network h(s) (same widths) trained along; the published reward stays f. Needs
    /// --inputs state. h is kept in --out as shaping.safetensors.
    #[arg(long)]
    pub shaping: bool,
    /// DAC's absorbing state: f gets an absorbing-state input, every terminated transition
    /// (expert's and agent's) adds an absorbing-state sample to its side, and the SAC learner
    /// pays a terminated transition γ/(1 − γ)·f(absorbing). For envs that end episodes early
    /// (Hopper, Walker): without it a reward that is negative where the agent goes teaches it
    /// to end episodes. Not with --shaping.
    #[arg(long)]
    pub absorbing: bool,
    /// The discount of the shaping term and of the absorbing state's value (the learner's γ).
    #[arg(long, default_value_t = 0.99)]
    pub gamma: f64,
    /// The published reward is f clipped to ± this.
    #[arg(long, default_value_t = 10.0)]
    pub reward_clip: f32,
    /// Bound every weight matrix's largest singular value to this after each step (0: off):
    /// a Lipschitz bound on f (and h) in the normalized inputs, so the discriminator cannot
    /// separate expert from agent with an arbitrarily steep wall.
    #[arg(long, default_value_t = 0.0)]
    pub spectral_bound: f64,
    /// Weight λ of a gradient penalty on f (0: off): λ·(‖∇f‖ − 1)² at random points between
    /// expert and agent inputs (WGAN-GP, as DAC uses it; DAC's λ is 10).
    #[arg(long, default_value_t = 0.0)]
    pub grad_penalty: f64,
    /// Stop after this many discriminator steps (0: until SIGINT/SIGTERM).
    #[arg(long, default_value_t = 0)]
    pub updates: u64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Run directory: the reward network (resumed from on restart) and metrics.jsonl.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Start a fresh network even if --out holds one.
    #[arg(long)]
    pub fresh: bool,
    /// Prometheus metrics endpoint (version, loss, accuracies).
    #[arg(long)]
    pub metrics_listen: Option<SocketAddr>,
    /// TLS and the bearer token of --listen's server.
    #[command(flatten)]
    pub security: crate::server::SecurityFlags,
    /// Give up when replay has given no batch for this many seconds.
    #[arg(long, default_value_t = 300)]
    pub replay_timeout: u64,
}

fn config(a: &RewardConfig) -> DiscriminatorConfig {
    DiscriminatorConfig {
        hidden: a.hidden.clone(),
        lr: a.lr,
        weight_decay: a.weight_decay,
        reward_clip: a.reward_clip,
        state_only: a.inputs == "state",
        spectral_bound: a.spectral_bound,
        grad_penalty: a.grad_penalty,
        absorbing_gamma: a.absorbing.then_some(a.gamma),
    }
}

/// Why the reward learner stopped early.
#[derive(Debug, thiserror::Error)]
pub enum RewardLearnerError {
    #[error("--batch, --steps-per-update and --publish-every must be at least 1")]
    ZeroKnob,
    #[error("--shaping needs --inputs state (AIRL's shaping is for a state-only reward)")]
    ShapingNeedsStateOnly,
    #[error("--absorbing and --shaping do not go together (the potential has no absorbing state)")]
    ShapingWithAbsorbing,
    #[error("--gamma {0} is not in [0, 1]")]
    Gamma(f64),
    #[error("demos {path}: {source}")]
    Demos { path: PathBuf, source: DemosError },
    #[error("{0} holds no transitions")]
    NoDemos(PathBuf),
    #[error("the reward learner is for box actions; {0} has discrete ones")]
    DiscreteActions(String),
    #[error("{path}: demos of ({obs}, {act}) for {env} with ({env_obs}, {env_act})")]
    DemoShape {
        path: PathBuf,
        obs: usize,
        act: usize,
        env: String,
        env_obs: usize,
        env_act: usize,
    },
    #[error("{path} does not fit: {why}; pass --fresh or another --out")]
    ResumeMismatch { path: PathBuf, why: String },
    #[error("replay has no table {0:?}")]
    NoTable(String),
    #[error("no batch from replay for {secs} s (last error: {last})")]
    ReplayTimeout { secs: u64, last: String },
    #[error(transparent)]
    Env(#[from] maxent_core::env::EnvError),
    #[error(transparent)]
    Reward(#[from] RewardError),
    #[error(transparent)]
    Sac(#[from] SacError),
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error("starting the reward learner's gRPC server: {0}")]
    Server(#[from] ServerError),
    #[error(transparent)]
    Publish(#[from] PublishError),
    #[error(transparent)]
    Replay(#[from] maxent_proto::client::ClientError),
    #[error("policy weights: {0}")]
    Policy(#[from] WeightSourceError),
    #[error("the reward learner's gRPC security: {0}")]
    Security(#[from] maxent_proto::serving::SecurityError),
}

/// What a finished (or stopped) reward learner reports.
#[derive(Clone, Debug, Serialize)]
pub struct RewardSummary {
    pub version: u64,
    pub form: String,
    pub loss: f64,
    pub expert_acc: f64,
    pub agent_acc: f64,
    pub wall_s: f64,
    pub run_dir: String,
}

/// Runs the reward learner until `a.updates` steps (0: until `stop`), publishing as it goes.
pub fn run(a: &RewardConfig, stop: &Stop) -> Result<RewardSummary, RewardLearnerError> {
    let t0 = Instant::now();
    if a.batch == 0 || a.steps_per_update == 0 || a.publish_every == 0 {
        return Err(RewardLearnerError::ZeroKnob);
    }
    if a.shaping && a.inputs != "state" {
        return Err(RewardLearnerError::ShapingNeedsStateOnly);
    }
    if a.shaping && a.absorbing {
        return Err(RewardLearnerError::ShapingWithAbsorbing);
    }
    // The absorbing state's value γ/(1 − γ) needs γ < 1.
    if !(0.0..=1.0).contains(&a.gamma) || (a.absorbing && a.gamma == 1.0) {
        return Err(RewardLearnerError::Gamma(a.gamma));
    }
    let demos = Demos::load(&a.demos).map_err(|source| RewardLearnerError::Demos {
        path: a.demos.clone(),
        source,
    })?;
    if demos.is_empty() {
        return Err(RewardLearnerError::NoDemos(a.demos.clone()));
    }
    let env = maxent_proto::envs::open_default(&demos.env_id, 1)?;
    let (obs_space, act_space) = (env.observation_space(), env.action_space());
    if act_space.is_discrete() {
        return Err(RewardLearnerError::DiscreteActions(demos.env_id.clone()));
    }
    if obs_space.flat_dim() != demos.obs_dim || act_space.flat_dim() != demos.act_dim {
        return Err(RewardLearnerError::DemoShape {
            path: a.demos.clone(),
            obs: demos.obs_dim,
            act: demos.act_dim,
            env: demos.env_id.clone(),
            env_obs: obs_space.flat_dim(),
            env_act: act_space.flat_dim(),
        });
    }
    let dir = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/reward-{}-s{}", demos.env_id, a.seed)));
    let mut run = RunDir::open(&dir)?;
    let file = run.file(REWARD_FILE);
    let cfg = config(a);
    let mut rng = Rng::seed(a.seed);
    let (net, resumed) = if file.exists() && !a.fresh {
        let bytes = std::fs::read(&file)?;
        let (net, meta) = RewardNet::from_bytes(&bytes)?;
        if (net.obs_dim(), net.act_dim()) != (demos.obs_dim, demos.act_dim) {
            return Err(RewardLearnerError::ResumeMismatch {
                path: file,
                why: "it is for other dimensions".into(),
            });
        }
        if net.absorbing_gamma() != cfg.absorbing_gamma {
            return Err(RewardLearnerError::ResumeMismatch {
                path: file,
                why: format!(
                    "its absorbing-state discount is {:?}, not {:?}",
                    net.absorbing_gamma(),
                    cfg.absorbing_gamma
                ),
            });
        }
        if net.uses_action() == cfg.state_only {
            let has = if net.uses_action() {
                "state-action"
            } else {
                "state"
            };
            return Err(RewardLearnerError::ResumeMismatch {
                path: file,
                why: format!("it has a reward of {has}, not --inputs {}", a.inputs),
            });
        }
        let v: u64 = meta
            .get("version")
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
        tracing::info!(
            version = v,
            "resumed the reward network from {}",
            file.display()
        );
        (net, v)
    } else {
        let (mut offset, mut scale) = normalization(&obs_space, &demos.observations);
        if !cfg.state_only {
            let (ao, asc) = normalization(&act_space, &demos.actions);
            offset.extend(ao);
            scale.extend(asc);
        }
        (
            RewardNet::new(
                demos.obs_dim,
                demos.act_dim,
                offset,
                scale,
                &cfg,
                &mut rng.fork(1),
            )?,
            0,
        )
    };
    let shaping_file = run.file(SHAPING_FILE);
    let potential = if !a.shaping {
        None
    } else if resumed > 0 && shaping_file.exists() {
        let (h, _) = RewardNet::from_bytes(&std::fs::read(&shaping_file)?)?;
        Some(h)
    } else {
        Some(net.potential(&a.hidden, &mut rng.fork(2))?)
    };
    let mut disc = Discriminator::new(net, cfg);
    if let Some(h) = potential {
        disc = disc.with_shaping(h, a.gamma)?;
    }
    let registry = Metrics::new();
    let g_version = registry.gauge(
        "maxent_reward_version",
        "The last reward network version published (one per discriminator step).",
    );
    let g_loss = registry.gauge("maxent_reward_loss", "The discriminator's logistic loss.");
    let g_expert = registry.gauge(
        "maxent_reward_expert_accuracy",
        "Fraction of expert transitions the discriminator calls expert.",
    );
    let g_agent = registry.gauge(
        "maxent_reward_agent_accuracy",
        "Fraction of agent transitions the discriminator calls agent.",
    );
    if let Some(addr) = a.metrics_listen {
        let bound = registry.serve(addr)?;
        tracing::info!("metrics at http://{bound}/metrics");
    }
    let grpc = match a.listen {
        Some(addr) => {
            let spec =
                maxent_proto::weights_grpc::policy_spec(&demos.env_id, &obs_space, &act_space);
            let opts = ServerOptions {
                no_act: Some(
                    "this is the reward learner: it streams reward networks and does not act"
                        .into(),
                ),
                security: a.security.security()?,
                ..Default::default()
            };
            let h = LearnerServer::start_training(addr, spec, opts, a.updates, resumed)?;
            tracing::info!("reward gRPC at {}", h.url());
            Some(h)
        }
        None => None,
    };
    let mut out = Outlets::new(a.publish.as_deref(), grpc, Some(file))?;
    let mut policy_sub = match &a.policy {
        Some(url) => Some(WeightSource::connect(url)?),
        None => None,
    };
    let mut policy: Option<Sac> = None;
    let mut replay = ReplayClient::connect(&a.replay)?;
    let meta = |version: u64, form: &str| -> HashMap<String, String> {
        let mut m = HashMap::new();
        m.insert("version".into(), version.to_string());
        m.insert("env".into(), demos.env_id.clone());
        m.insert("form".into(), form.into());
        m.insert("reward_inputs".into(), a.inputs.clone());
        if a.shaping {
            m.insert("shaping_gamma".into(), a.gamma.to_string());
        }
        if a.recent > 0 {
            m.insert("recent".into(), a.recent.to_string());
        }
        if a.grad_penalty > 0.0 {
            m.insert("grad_penalty".into(), a.grad_penalty.to_string());
        }
        m.insert("demos".into(), a.demos.display().to_string());
        m
    };
    let form = match (a.policy.is_some(), a.shaping) {
        (true, false) => "airl",
        (true, true) => "airl-shaped",
        (false, false) => "logit",
        (false, true) => "logit-shaped",
    };
    // Versions continue from a resumed network's: the learner orders by (epoch, version) on
    // gRPC, and by version on shm.
    let mut version = resumed;
    let mut published = 0;
    if version > 0 {
        out.publish(version, disc.net.to_bytes(&meta(version, form))?)?;
        published = version;
    }
    let n_demo = demos.len();
    let (od, ad) = (demos.obs_dim, demos.act_dim);
    let mut eo = vec![0.0f32; a.batch * od];
    let mut ea = vec![0.0f32; a.batch * ad];
    let mut en = vec![0.0f32; a.batch * od];
    let mut et = vec![false; a.batch];
    let mut inserted = 0u64;
    let mut min_steps = a.min_steps;
    let mut last_batch = Instant::now();
    let mut last_report = Instant::now();
    let mut steps_here = 0u64;
    let mut stats = Default::default();
    let timeout = Duration::from_secs(a.replay_timeout.max(1));
    loop {
        if stop.requested() {
            break;
        }
        if a.updates > 0 && version >= a.updates {
            break;
        }
        if let Some(sub) = policy_sub.as_mut() {
            if let Some((_, bytes)) = sub.latest()? {
                match policy.as_mut() {
                    Some(p) => p.load_policy_bytes(&bytes)?,
                    None => {
                        policy = Some(Sac::from_policy_bytes(&bytes, &candle_core::Device::Cpu)?)
                    }
                }
            }
        }
        // How many steps (in all, a resumed network's included) the env steps so far allow.
        let allowed = |inserted: u64, min_steps: Option<u64>| match min_steps {
            Some(m) if inserted >= m => 1 + (inserted - m) / a.steps_per_update,
            _ => 0,
        };
        if version >= allowed(inserted, min_steps) {
            match replay.info(Duration::from_secs(1)) {
                Ok(i) => {
                    let t = i
                        .tables
                        .iter()
                        .find(|t| t.name == a.table)
                        .ok_or_else(|| RewardLearnerError::NoTable(a.table.clone()))?;
                    inserted = t.inserted;
                    min_steps = min_steps.or_else(|| {
                        Some(
                            t.limiter
                                .as_ref()
                                .map_or(1, |l| l.min_size_to_sample.max(1)),
                        )
                    });
                }
                Err(e) => tracing::debug!("replay info: {e}"),
            }
            if version >= allowed(inserted, min_steps) {
                if last_batch.elapsed() > timeout {
                    return Err(RewardLearnerError::ReplayTimeout {
                        secs: timeout.as_secs(),
                        last: "no new agent data".into(),
                    });
                }
                std::thread::sleep(Duration::from_millis(20));
                continue;
            }
        }
        let window = (a.recent > 0).then_some(a.recent);
        let agent = match replay.sample_newest(&a.table, a.batch, window, Duration::from_secs(1)) {
            Ok(s) => s.batch,
            Err(e) => {
                tracing::debug!("sample: {e}");
                if last_batch.elapsed() > timeout {
                    return Err(RewardLearnerError::ReplayTimeout {
                        secs: timeout.as_secs(),
                        last: e.to_string(),
                    });
                }
                std::thread::sleep(Duration::from_millis(20));
                continue;
            }
        };
        last_batch = Instant::now();
        for r in 0..a.batch {
            let i = rng.below(n_demo);
            eo[r * od..(r + 1) * od].copy_from_slice(&demos.observations[i * od..(i + 1) * od]);
            ea[r * ad..(r + 1) * ad].copy_from_slice(&demos.actions[i * ad..(i + 1) * ad]);
            en[r * od..(r + 1) * od]
                .copy_from_slice(&demos.next_observations[i * od..(i + 1) * od]);
            et[r] = demos.terminated[i];
        }
        // The structured form needs π, which the learner publishes after its first update,
        // and the learner waits for a reward: until π arrives the steps use g = f (the
        // actors' warm-up actions are uniform, a constant log π).
        let (lp_e, lp_a) = match &policy {
            Some(p) => (
                Some(p.log_prob(&eo, &ea)?),
                Some(p.log_prob(&agent.obs, &agent.action)?),
            ),
            None => (None, None),
        };
        // Each terminated transition enters the absorbing state: one sample of it per
        // terminated row, on that row's side.
        let (abs_e, abs_a) = if a.absorbing {
            let count = |t: &[bool]| t.iter().filter(|&&t| t).count();
            (count(&et), count(&agent.terminated))
        } else {
            (0, 0)
        };
        stats = disc.step(
            Samples::new(&eo, &ea, lp_e.as_deref())
                .with_next(&en, &et)
                .with_absorbing(abs_e),
            Samples::new(&agent.obs, &agent.action, lp_a.as_deref())
                .with_next(&agent.next_obs, &agent.terminated)
                .with_absorbing(abs_a),
        )?;
        steps_here += 1;
        version += 1;
        if steps_here == 1 || version % a.publish_every == 0 {
            save_potential(&disc, &shaping_file, version)?;
            out.publish(version, disc.net.to_bytes(&meta(version, form))?)?;
            published = version;
            g_version.set(version as f64);
            g_loss.set(stats.loss);
            g_expert.set(stats.expert_acc);
            g_agent.set(stats.agent_acc);
            if let Some(h) = out.grpc() {
                if steps_here == 1 {
                    h.set_state(state::TRAINING);
                }
                h.update_info(|i| {
                    i.updates = version;
                    i.updates_per_s = steps_here as f64 / t0.elapsed().as_secs_f64().max(1e-9);
                    i.env_steps_sampled = version * a.batch as u64;
                });
            }
        }
        if last_report.elapsed() >= Duration::from_secs(2) {
            last_report = Instant::now();
            let s = &stats;
            run.log(&serde_json::json!({
                "kind": "reward", "version": version, "env_steps": inserted,
                "loss": s.loss, "expert_acc": s.expert_acc, "agent_acc": s.agent_acc,
                "expert_f": s.expert_f, "agent_f": s.agent_f, "form": form, "inputs": a.inputs,
                "grad_penalty": s.grad_penalty, "grad_norm": s.grad_norm,
                "absorbing_f": disc.net.absorbing_reward()?,
                "recent": a.recent,
                "wall_s": t0.elapsed().as_secs_f64(),
            }))?;
            tracing::info!(
                version,
                env_steps = inserted,
                loss = s.loss,
                expert_acc = s.expert_acc,
                agent_acc = s.agent_acc,
                "reward"
            );
        }
    }
    if version > published {
        save_potential(&disc, &shaping_file, version)?;
        out.publish(version, disc.net.to_bytes(&meta(version, form))?)?;
    }
    if let Some(h) = out.grpc() {
        h.set_state(state::DONE);
    }
    let summary = RewardSummary {
        version,
        form: form.to_string(),
        loss: stats.loss,
        expert_acc: stats.expert_acc,
        agent_acc: stats.agent_acc,
        wall_s: t0.elapsed().as_secs_f64(),
        run_dir: dir.display().to_string(),
    };
    let mut record = serde_json::to_value(&summary).map_err(std::io::Error::other)?;
    record["kind"] = "summary".into();
    run.log(&record)?;
    Ok(summary)
}

/// Writes the shaping potential (if any) to `path` atomically, before the reward of the same
/// version is published: a restart that resumes the reward finds an `h` at least as new.
fn save_potential(
    disc: &Discriminator,
    path: &std::path::Path,
    version: u64,
) -> Result<(), RewardLearnerError> {
    if let Some(h) = disc.potential() {
        let mut m = HashMap::new();
        m.insert("version".into(), version.to_string());
        m.insert("role".into(), "shaping potential h(s)".into());
        maxent_core::sac::checkpoint::write_atomic(path, &h.to_bytes(&m)?)?;
    }
    Ok(())
}
