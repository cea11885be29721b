//! `maxent train`: SAC in one process — the actor's collector, a replay table and the SAC
//! update, the same code the cluster's processes run — with a run directory and a summary.
//!
//! [`TrainArgs`] are the flags, [`TrainConfig`] what a run was started with (its
//! `config.json`), [`run`] the process: [`train`] with a config, resumed or fresh.

use candle_core::{Device, Tensor};
use maxent_actor::{Collector, EpisodeStat};
use maxent_core::batch::Batch;
use maxent_core::irl::adversarial::RewardNet;
use maxent_core::rng::Rng;
use maxent_core::sac::{checkpoint, EntCoef, Sac, SacConfig, UpdateStats};
use maxent_learner::tensorboard::EventWriter;
pub use maxent_learner::threads::{ParallelCritics, Toggle};
use maxent_learner::LearningCurve;
use maxent_learner::{preset, run_dir, Evaluator, RunDir};
use maxent_proto::envs;
use maxent_proto::stop::Stop;
use maxent_replay::Table;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct TrainArgs {
    /// The environment: a built-in id (Pendulum-v1, CartPole-v1, MountainCarContinuous-v0),
    /// gym:ID for any Gymnasium id (MuJoCo's HalfCheetah-v5, a user's my_pkg:Robot-v0: a Python
    /// env host started and supervised here, see --python), or grpc://HOST:PORT/ID for a host
    /// that runs elsewhere. Default: the --preset file's env, else Pendulum-v1.
    #[arg(long)]
    pub env: Option<String>,
    /// Env steps to train for (default: the preset's).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Seed for every random draw (networks, exploration, env resets).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Run directory (default: runs/train-ENV-sSEED-UNIXTIME).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// A TOML preset file instead of the embedded one for --env (see deploy/presets/).
    #[arg(long)]
    pub preset: Option<PathBuf>,
    /// Continue the run in this directory from its last checkpoint (to --steps in total).
    #[arg(long, conflicts_with_all = ["out", "preset"])]
    pub resume: Option<PathBuf>,
    /// Deterministic episodes for each evaluation.
    #[arg(long, default_value_t = 10)]
    pub eval_episodes: usize,
    /// Env steps between evaluations during training (default: a tenth of the run).
    #[arg(long)]
    pub eval_every: Option<u64>,
    /// Env steps between checkpoints (the last one is always written).
    #[arg(long, default_value_t = 10_000)]
    pub checkpoint_every: u64,
    /// Environments stepped together by the collector.
    #[arg(long, default_value_t = 1)]
    pub envs: usize,
    /// Override the preset's learning rate.
    #[arg(long)]
    pub learning_rate: Option<f64>,
    /// Override the preset's batch size.
    #[arg(long)]
    pub batch_size: Option<usize>,
    /// Override the preset's random warm-up steps.
    #[arg(long)]
    pub learning_starts: Option<usize>,
    /// Override the temperature: "auto", "auto_INIT" (learned from INIT) or a fixed number.
    #[arg(long)]
    pub ent_coef: Option<EntCoef>,
    /// How to explore (see `maxent actor --help`): `policy` (SAC's own sampling), `pink`
    /// (temporally correlated noise in the policy's sample), `colored:beta=B`, `eps:…`,
    /// `bandit:…`. Default: the preset's (`pink` for MountainCarContinuous-v0), else policy.
    #[arg(long)]
    pub explore: Option<maxent_actor::ExplorationSpec>,
    /// Reward transfer: train on this frozen reward network (a `reward.safetensors` that
    /// `maxent reward` or `up --irl` wrote) instead of the env's reward, which is hidden from
    /// learning: every sampled batch is relabeled with it. Training episodes and evaluations
    /// still report the env's true return.
    #[arg(long, conflicts_with = "resume")]
    pub reward: Option<PathBuf>,
    /// Prioritized replay (Schaul et al. 2016, proportional): transitions drawn with
    /// probability ∝ (|δ| + 1e-6)^0.6, each critic loss weighted by its importance weight
    /// (N·P(i))^(−β)/max, β annealed linearly from 0.4 to 1 over the run, and every update's
    /// |TD errors| written back as the priorities. (A resumed run starts its priorities over.)
    #[arg(long)]
    pub prioritized: bool,
    #[command(flatten)]
    pub parallel_critics: ParallelCritics,
    /// Collect and update one after the other on one thread. By default the env step (and
    /// the action it needs) runs while the updates the previous step triggered run on a
    /// second thread, acting with the weights from before those updates: one update of
    /// policy lag, the same data and update-to-data ratio.
    #[arg(long)]
    pub sequential: bool,
}

/// Everything a run was started with, written to config.json (and read back by --resume).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainConfig {
    pub env: String,
    pub steps: u64,
    pub seed: u64,
    pub eval_episodes: usize,
    pub eval_every: u64,
    pub checkpoint_every: u64,
    pub envs: usize,
    pub sac: SacConfig,
    #[serde(default)]
    pub parallel_critics: bool,
    /// The policy's gradient beside the critics' (see `--overlap-policy`); runs from before it
    /// read as off.
    #[serde(default)]
    pub overlap_policy: bool,
    /// Collect on one thread and update on another (see `--sequential`); runs from before
    /// it read as sequential.
    #[serde(default)]
    pub overlap: bool,
    /// The exploration spec's text (`policy` in runs from before it was recorded).
    #[serde(default = "policy_text")]
    pub explore: String,
    /// Prioritized replay (see `--prioritized`).
    #[serde(default)]
    pub prioritized: bool,
    /// The frozen reward network trained on (absolute path), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reward: Option<PathBuf>,
}

fn policy_text() -> String {
    "policy".into()
}

/// The last line of `--json`.
#[derive(Debug, Serialize)]
pub struct Summary {
    pub env: String,
    pub steps: u64,
    pub seed: u64,
    pub eval_return_mean: f64,
    pub eval_return_std: f64,
    pub updates_per_s: f64,
    pub wall_s: f64,
    pub updates: u64,
    pub env_steps_per_s: f64,
    /// Updates skipped by the non-finite guard (see `UpdateStats::skipped`).
    pub skipped_updates: u64,
    pub run_dir: String,
}

/// Why training stopped early.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// Flags that do not fit together, or a bad value.
    #[error("{0}")]
    Invalid(String),
    #[error("preset: {0}")]
    Preset(#[from] maxent_learner::preset::PresetError),
    #[error(transparent)]
    Env(#[from] maxent_core::env::EnvError),
    #[error(transparent)]
    Sac(#[from] maxent_core::sac::SacError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    #[error(transparent)]
    Table(#[from] maxent_replay::TableError),
    #[error(transparent)]
    Eval(#[from] maxent_learner::eval::EvalError),
    #[error(transparent)]
    Explore(#[from] maxent_actor::ExplorationError),
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    #[error("--resume {dir}: {why}")]
    Resume { dir: PathBuf, why: String },
    #[error("the run in {dir} already has {steps} steps; pass --steps above that to continue")]
    AlreadyDone { dir: PathBuf, steps: u64 },
    #[error("stopped at {steps} env steps; checkpoint saved in {dir}, `--resume` continues")]
    Stopped { steps: u64, dir: PathBuf },
}

type Result<T> = std::result::Result<T, TrainError>;

fn config_from_args(a: &TrainArgs) -> Result<TrainConfig> {
    let p = match &a.preset {
        Some(path) => {
            let mut p = preset::read(path)?;
            match a.env.as_ref() {
                Some(env) if envs::env_id(env) != envs::env_id(&p.env) => {
                    return Err(TrainError::Invalid(format!(
                        "--env {env} disagrees with the preset's env {}",
                        p.env
                    )));
                }
                // The preset's id, where it runs: built in, gym: or a host's URL.
                Some(env) => p.env = env.clone(),
                None => p.env = preset_env(&p.env),
            }
            p
        }
        None => {
            let env = a.env.clone().unwrap_or_else(|| "Pendulum-v1".into());
            match preset::embedded(&env) {
                Some(p) => preset::Preset { env, ..p? },
                None => {
                    // The generic default is sized from the spaces: open the env once.
                    let e = envs::open_default(&env, 1)?;
                    preset::generic(&env, &e.action_space())
                }
            }
        }
    };
    let explore = a.explore.clone().unwrap_or_else(|| p.exploration());
    let mut sac = p.sac;
    if let Some(lr) = a.learning_rate {
        sac.learning_rate = lr;
    }
    if let Some(b) = a.batch_size {
        sac.batch_size = b;
    }
    if let Some(l) = a.learning_starts {
        sac.learning_starts = l;
    }
    if let Some(e) = a.ent_coef {
        sac.ent_coef = e;
    }
    sac.validate().map_err(|e| TrainError::Invalid(e.0))?;
    let steps = a.steps.unwrap_or(p.steps);
    if steps == 0 {
        return Err(TrainError::Invalid("--steps must be at least 1".into()));
    }
    if a.envs == 0 {
        return Err(TrainError::Invalid("--envs must be at least 1".into()));
    }
    Ok(TrainConfig {
        env: p.env,
        steps,
        seed: a.seed,
        eval_episodes: a.eval_episodes.max(1),
        eval_every: a.eval_every.unwrap_or((steps / 10).max(1)),
        checkpoint_every: a.checkpoint_every.max(1),
        envs: a.envs,
        sac,
        parallel_critics: a.parallel_critics.resolve(),
        overlap_policy: a.parallel_critics.overlap().map_err(TrainError::Invalid)?,
        overlap: !a.sequential,
        explore: explore.to_string(),
        prioritized: a.prioritized,
        reward: match &a.reward {
            Some(p) => Some(
                std::fs::canonicalize(p)
                    .map_err(|e| TrainError::Invalid(format!("--reward {}: {e}", p.display())))?,
            ),
            None => None,
        },
    })
}

/// The env a preset file names, as an env name: a built-in id or a URL stays, any other
/// Gymnasium id runs as `gym:ID`.
fn preset_env(env: &str) -> String {
    match envs::EnvName::parse(env) {
        Ok(envs::EnvName::BuiltIn(id)) if maxent_core::env::make(&id).is_err() => {
            format!("gym:{id}")
        }
        _ => env.to_string(),
    }
}

/// β of prioritized replay at the start of a run (annealed to 1 by its end).
const PER_BETA0: f64 = 0.4;

/// Counters saved with the checkpoint so a resumed run continues where it stopped.
#[derive(Debug, Default, Serialize, Deserialize)]
struct Progress {
    env_steps: u64,
    episodes: u64,
    update_seconds: f64,
    #[serde(default)]
    skipped_updates: u64,
}

/// Trains as the flags say (a fresh run, or `--resume DIR`) and returns the run's config and
/// summary.
pub fn run(a: &TrainArgs, stop: &Stop) -> Result<(TrainConfig, Summary)> {
    let (cfg, dir, resume) = match &a.resume {
        Some(dir) => {
            let text = std::fs::read_to_string(dir.join(run_dir::CONFIG)).map_err(|e| {
                TrainError::Resume {
                    dir: dir.clone(),
                    why: format!("no config.json ({e})"),
                }
            })?;
            let mut cfg: TrainConfig = serde_json::from_str(&text)?;
            if let Some(s) = a.steps {
                cfg.steps = s;
            }
            (cfg, dir.clone(), true)
        }
        None => {
            let cfg = config_from_args(a)?;
            let dir = a.out.clone().unwrap_or_else(|| {
                maxent_learner::run_dir::default_path("train", &cfg.env, cfg.seed)
            });
            (cfg, dir, false)
        }
    };
    let summary = train(&cfg, &dir, resume, stop)?;
    Ok((cfg, summary))
}

/// Runs (or resumes) training to `cfg.steps` env steps in `dir`.
/// Runs (or resumes) training to `cfg.steps` env steps in `dir`; a stop request checkpoints
/// and returns [`TrainError::Stopped`].
pub fn train(cfg: &TrainConfig, dir: &Path, resume: bool, stop: &Stop) -> Result<Summary> {
    let t0 = Instant::now();
    let device = Device::Cpu;
    let mut rng = Rng::seed(cfg.seed);
    // The env is opened before anything is written: a bad --env leaves no run directory.
    let env = envs::open_default(&cfg.env, cfg.envs)?;
    let (obs_space, act_space) = (env.observation_space(), env.action_space());
    let explore: maxent_actor::ExplorationSpec = cfg
        .explore
        .parse()
        .map_err(|e| TrainError::Invalid(format!("explore: {e}")))?;
    maxent_actor::check_exploration_space(&explore, &act_space)
        .map_err(|e| TrainError::Invalid(format!("--explore {explore}: {e}")))?;
    let reward = match &cfg.reward {
        Some(path) => {
            let (od, ad) = (obs_space.flat_dim(), act_space.flat_dim());
            let net = crate::read_reward(path, &cfg.env, od, ad).map_err(TrainError::Invalid)?;
            tracing::info!(
                "training on the frozen reward {} (the env's reward is hidden)",
                path.display()
            );
            Some(net)
        }
        None => None,
    };
    let mut collector_rng = rng.fork(1);
    let mut run = RunDir::open(dir)?;
    let mut sac = Sac::new(
        cfg.sac.clone(),
        &obs_space,
        &act_space,
        &mut rng.fork(2),
        &device,
    )?;
    sac.set_parallel(cfg.parallel_critics);
    sac.set_overlap(cfg.overlap_policy);
    let spec = maxent_core::batch::BatchSpec {
        obs_dim: obs_space.flat_dim(),
        act_dim: act_space.flat_dim(),
    };
    let mut table = if cfg.prioritized {
        Table::with_sampler(
            "replay",
            spec,
            cfg.sac.buffer_size,
            maxent_replay::sampler::SamplerKind::prioritized_default(),
            None,
        )?
    } else {
        Table::new("replay", spec, cfg.sac.buffer_size)
    };
    let mut progress = Progress::default();
    if resume {
        let (tensors, meta) =
            checkpoint::load(&run.file(run_dir::CHECKPOINT), &device).map_err(|e| {
                TrainError::Resume {
                    dir: dir.to_path_buf(),
                    why: format!("loading the checkpoint: {e}"),
                }
            })?;
        sac.load_state(&tensors, &meta)?;
        progress = serde_json::from_str(meta.get("progress").map(String::as_str).unwrap_or("{}"))?;
        load_table(&run.file(run_dir::REPLAY), &mut table).map_err(|e| TrainError::Resume {
            dir: dir.to_path_buf(),
            why: format!("loading the replay table: {e}"),
        })?;
        // A resumed run draws from a stream fixed by the seed and the step it resumed at.
        rng = Rng::seed(maxent_core::rng::resume_seed(cfg.seed, progress.env_steps));
        collector_rng = rng.fork(1);
        tracing::info!(
            env_steps = progress.env_steps,
            updates = sac.updates(),
            "resumed"
        );
    } else {
        run.write_config(cfg)?;
    }
    if progress.env_steps >= cfg.steps {
        return Err(TrainError::AlreadyDone {
            dir: dir.to_path_buf(),
            steps: progress.env_steps,
        });
    }
    // Updates (and their replay draws) take their own stream, so the two threads of an
    // overlapped run draw in a fixed order.
    let mut update_rng = rng.fork(3);
    // Overlapped: the thread the updates run on (one for the run: gemm keeps per-thread
    // buffers) and the policy the env steps with (refreshed after each round of updates).
    let mut overlap = if cfg.overlap {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .thread_name(|_| "train-update".into())
            .build()
            .map_err(|e| TrainError::Invalid(format!("starting the update thread: {e}")))?;
        Some((pool, Sac::from_policy_bytes(&sac.policy_bytes()?, &device)?))
    } else {
        None
    };
    // The gradient steps the last env step triggered and that have not run yet.
    let mut pending = false;
    let mut collector = Collector::new(env, 0, &mut collector_rng)?;
    // `policy` draws exactly what `sac.act(obs, false, rng)` does, and leaves `rng` untouched
    // here; a bandit or colored noise forks its own stream off it.
    let mut exploration = maxent_actor::Exploration::new(&explore, 0, 1, cfg.envs, &mut rng)
        .map_err(|e| TrainError::Invalid(format!("--explore {explore}: {e}")))?;
    let mut evaluator = Evaluator::new(&cfg.env, cfg.eval_episodes);
    // Every process run writes its own event file; TensorBoard reads them all from `dir`.
    let mut tb = EventWriter::create(dir)?;
    let mut step_batch = Batch::with_capacity(collector.spec(), cfg.envs);
    let mut learn = Learn {
        cfg,
        reward: reward.as_ref(),
        sample: Batch::with_capacity(collector.spec(), cfg.sac.batch_size),
        priorities: Vec::new(),
        beta: PER_BETA0,
    };
    let mut finished: Vec<EpisodeStat> = Vec::new();
    // The last 10 training episodes' (return, length).
    let mut recent: std::collections::VecDeque<(f64, usize)> = Default::default();
    let mut last_eval: Option<f64> = None;
    let mut curve = LearningCurve::default();
    let mut last_report = Instant::now();
    let start_steps = progress.env_steps;
    let start_time = Instant::now();
    let mut stats = UpdateStats::default();
    let learning_starts = cfg.sac.learning_starts as u64;
    let mut next_eval = (progress.env_steps / cfg.eval_every + 1) * cfg.eval_every;
    let mut next_ckpt = (progress.env_steps / cfg.checkpoint_every + 1) * cfg.checkpoint_every;

    while progress.env_steps < cfg.steps {
        if stop.requested() {
            if std::mem::take(&mut pending) {
                let u = gradient_steps(&mut learn, &mut sac, &mut table, &mut update_rng)?;
                merge(&mut progress, &mut stats, u);
            }
            save_all(&run, &sac, &table, &progress, cfg)?;
            return Err(TrainError::Stopped {
                steps: progress.env_steps,
                dir: dir.to_path_buf(),
            });
        }
        let warmup = progress.env_steps < learning_starts;
        // The updates the last step triggered run meanwhile on the update thread; the env
        // steps with the policy from before them.
        let mut collect = |policy: &Sac| -> Result<()> {
            collector.step(
                |obs| -> Result<Vec<f32>> {
                    if warmup {
                        Ok(exploration.warmup_actions(&act_space, &mut rng))
                    } else {
                        Ok(exploration.actions(obs, policy, &act_space, &mut rng)?)
                    }
                },
                policy.updates(),
                &mut step_batch,
                &mut finished,
            )?;
            Ok(())
        };
        // Only an overlapped run has updates pending here: a sequential one ran them at the
        // end of the step that triggered them.
        let round = std::mem::take(&mut pending);
        match overlap.as_mut() {
            Some((pool, policy)) if round => {
                let mut learned = None;
                let collected = pool.in_place_scope(|scope| {
                    let (sac, table, rng, learn) =
                        (&mut sac, &mut table, &mut update_rng, &mut learn);
                    let learned = &mut learned;
                    scope.spawn(move |_| {
                        *learned = Some(gradient_steps(learn, sac, table, rng));
                    });
                    collect(policy)
                });
                let u = learned.expect("the update job ran")?;
                collected?;
                merge(&mut progress, &mut stats, u);
                policy.copy_policy_from(&sac)?;
            }
            Some((_, policy)) => {
                collect(policy)?;
                // Behind only when an evaluation or checkpoint ran the pending updates early
                // (to see them): the env's policy takes them now, after this step, as it would
                // have without the early run, so how often a run evaluates or checkpoints does
                // not change what it collects.
                if policy.updates() != sac.updates() {
                    policy.copy_policy_from(&sac)?;
                }
            }
            None => collect(&sac)?,
        }
        if !step_batch.is_empty() {
            table.insert(&step_batch)?;
            let ids = &step_batch.episode_id[step_batch.len().saturating_sub(cfg.envs)..];
            exploration.episodes_finished(ids, &finished);
        }
        step_batch.clear();
        let before = progress.env_steps;
        progress.env_steps = collector.env_steps + start_steps;
        for e in finished.drain(..) {
            progress.episodes += 1;
            recent.push_back((e.ret, e.len));
            if recent.len() > 10 {
                recent.pop_front();
            }
        }
        // SB3's schedule: train every train_freq env steps once past learning_starts.
        if progress.env_steps > learning_starts
            && progress.env_steps / cfg.sac.train_freq as u64 > before / cfg.sac.train_freq as u64
        {
            // β from 0.4 to 1 over the run (the PER paper's linear annealing).
            learn.beta = PER_BETA0
                + (1.0 - PER_BETA0) * (progress.env_steps as f64 / cfg.steps as f64).min(1.0);
            pending = true;
        }
        let done = progress.env_steps >= cfg.steps;
        // Evaluations, checkpoints and the end see every update the steps so far triggered;
        // a sequential run updates here, after every step that triggers. An overlapped run's
        // env policy would have taken these updates only after the next step, and still does.
        let due = done || progress.env_steps >= next_eval || progress.env_steps >= next_ckpt;
        if pending && (due || overlap.is_none()) {
            pending = false;
            let u = gradient_steps(&mut learn, &mut sac, &mut table, &mut update_rng)?;
            merge(&mut progress, &mut stats, u);
        }
        if progress.env_steps >= next_eval && !done {
            next_eval += cfg.eval_every;
            let r = evaluator.evaluate(&sac, maxent_learner::eval::eval_seed(cfg.seed))?;
            last_eval = Some(r.mean);
            curve.push_eval(progress.env_steps, r.mean, r.std);
            run.log(&serde_json::json!({
                "kind": "eval", "step": progress.env_steps, "updates": sac.updates(),
                "eval_return_mean": r.mean, "eval_return_std": r.std,
                "eval_length_mean": r.mean_length,
                "wall_s": t0.elapsed().as_secs_f64(),
            }))?;
            let eval = [
                ("eval/mean_reward", r.mean),
                ("eval/std_reward", r.std),
                ("eval/mean_ep_length", r.mean_length),
            ];
            scalars(&mut tb, progress.env_steps, &eval)?;
        }
        if last_report.elapsed().as_secs_f64() >= 2.0 || done {
            last_report = Instant::now();
            let ups = sac.updates() as f64 / progress.update_seconds.max(1e-9);
            let ep = recent.iter().map(|e| e.0).sum::<f64>() / recent.len().max(1) as f64;
            let ep_len =
                recent.iter().map(|e| e.1 as f64).sum::<f64>() / recent.len().max(1) as f64;
            if !recent.is_empty() {
                curve.push_train(progress.env_steps, ep);
            }
            run.log(&serde_json::json!({
                "kind": "train", "step": progress.env_steps, "updates": sac.updates(),
                "episodes": progress.episodes, "ep_return_mean10": ep,
                "critic_loss": stats.critic_loss, "actor_loss": stats.actor_loss,
                "alpha": stats.alpha, "entropy": stats.entropy, "q_mean": stats.q_mean,
                "updates_per_s": ups, "wall_s": t0.elapsed().as_secs_f64(),
            }))?;
            tracing::info!(
                "[{:>6.1}s] step {}/{} | {} updates ({:.0}/s) | episode return {:.1} | eval {} | α {:.3}",
                t0.elapsed().as_secs_f64(),
                progress.env_steps,
                cfg.steps,
                sac.updates(),
                ups,
                ep,
                last_eval.map_or("-".into(), |v| format!("{v:.1}")),
                stats.alpha
            );
            let fps = (progress.env_steps - start_steps) as f64
                / start_time.elapsed().as_secs_f64().max(1e-9);
            let mut tags = vec![
                ("time/fps", fps),
                ("time/episodes", progress.episodes as f64),
            ];
            if !recent.is_empty() {
                tags.push(("rollout/ep_rew_mean", ep));
                tags.push(("rollout/ep_len_mean", ep_len));
            }
            if sac.updates() > 0 {
                tags.extend([
                    ("train/critic_loss", stats.critic_loss),
                    ("train/actor_loss", stats.actor_loss),
                    ("train/ent_coef", stats.alpha),
                    ("train/ent_coef_loss", stats.alpha_loss),
                    ("train/entropy", stats.entropy),
                    ("train/q_mean", stats.q_mean),
                    ("train/n_updates", sac.updates() as f64),
                    ("train/updates_per_s", ups),
                ]);
            }
            scalars(&mut tb, progress.env_steps, &tags)?;
        }
        if progress.env_steps >= next_ckpt && !done {
            next_ckpt += cfg.checkpoint_every;
            save_all(&run, &sac, &table, &progress, cfg)?;
        }
    }
    save_all(&run, &sac, &table, &progress, cfg)?;
    let r = evaluator.evaluate(&sac, maxent_learner::eval::eval_seed(cfg.seed))?;
    let wall = t0.elapsed().as_secs_f64();
    run.log(&serde_json::json!({
        "kind": "eval", "step": progress.env_steps, "updates": sac.updates(),
        "eval_return_mean": r.mean, "eval_return_std": r.std,
        "eval_length_mean": r.mean_length, "final": true, "wall_s": wall,
    }))?;
    let eval = [
        ("eval/mean_reward", r.mean),
        ("eval/std_reward", r.std),
        ("eval/mean_ep_length", r.mean_length),
    ];
    scalars(&mut tb, progress.env_steps, &eval)?;
    curve.push_eval(progress.env_steps, r.mean, r.std);
    if let Err(e) = curve.write(&run.file("learning_curve.png"), &cfg.env) {
        tracing::warn!("learning curve not written: {e:#}");
    }
    Ok(Summary {
        env: cfg.env.clone(),
        steps: progress.env_steps,
        seed: cfg.seed,
        eval_return_mean: r.mean,
        eval_return_std: r.std,
        updates_per_s: sac.updates() as f64 / progress.update_seconds.max(1e-9),
        wall_s: wall,
        updates: sac.updates(),
        env_steps_per_s: (progress.env_steps - start_steps) as f64
            / start_time.elapsed().as_secs_f64().max(1e-9),
        skipped_updates: progress.skipped_updates,
        run_dir: dir.display().to_string(),
    })
}

/// What the gradient steps need besides the agent, the table and their stream.
struct Learn<'a> {
    cfg: &'a TrainConfig,
    /// The frozen reward every sample is relabeled with (`--reward`).
    reward: Option<&'a RewardNet>,
    sample: Batch,
    priorities: Vec<f64>,
    /// Prioritized replay's β for the next round.
    beta: f64,
}

/// What one round of gradient steps did.
struct Learned {
    /// The stats of its last update that was not skipped.
    last: Option<UpdateStats>,
    /// Updates skipped for a non-finite value, and the stage of the last one.
    skipped: u64,
    stage: &'static str,
    seconds: f64,
}

/// The `gradient_steps` updates one env step triggers (SB3's schedule), each on a fresh
/// sample of `table`; prioritized replay gets every update's |TD errors| back.
fn gradient_steps(
    l: &mut Learn,
    sac: &mut Sac,
    table: &mut Table,
    rng: &mut Rng,
) -> Result<Learned> {
    let t = Instant::now();
    let mut out = Learned {
        last: None,
        skipped: 0,
        stage: "",
        seconds: 0.0,
    };
    let (cfg, n) = (l.cfg, l.cfg.sac.batch_size);
    for _ in 0..cfg.sac.gradient_steps {
        let keys = if cfg.prioritized {
            table.set_beta(l.beta)?;
            Some(table.sample(n, rng, &mut l.sample)?.keys)
        } else {
            table.sample_uniform(n, rng, &mut l.sample)?;
            None
        };
        if let Some(net) = l.reward {
            net.relabel(&mut l.sample)
                .map_err(|e| TrainError::Invalid(format!("relabeling with --reward: {e}")))?;
        }
        let s = sac.update(&l.sample, rng)?;
        match s.skipped {
            None => {
                if let Some(keys) = keys {
                    l.priorities.clear();
                    l.priorities
                        .extend(sac.td_errors().iter().map(|&d| d as f64));
                    table.update_priorities(&keys, &l.priorities)?;
                }
                out.last = Some(s);
            }
            Some(stage) => {
                out.skipped += 1;
                out.stage = stage;
            }
        }
    }
    out.seconds = t.elapsed().as_secs_f64();
    Ok(out)
}

/// Adds a round of gradient steps to the run's progress and last stats.
fn merge(progress: &mut Progress, stats: &mut UpdateStats, u: Learned) {
    progress.update_seconds += u.seconds;
    if let Some(s) = u.last {
        *stats = s;
    }
    for _ in 0..u.skipped {
        progress.skipped_updates += 1;
        if progress.skipped_updates.is_power_of_two() {
            tracing::warn!(
                skipped = progress.skipped_updates,
                "update skipped: a non-finite {} (the weights are unchanged)",
                u.stage
            );
        }
    }
}

/// Writes TensorBoard scalars at env step `step` and flushes them, so a running TensorBoard
/// sees each record as it is made.
fn scalars(tb: &mut EventWriter, step: u64, tags: &[(&str, f64)]) -> Result<()> {
    for &(tag, value) in tags {
        tb.scalar(tag, step as i64, value as f32)?;
    }
    tb.flush()?;
    Ok(())
}

fn save_all(
    run: &RunDir,
    sac: &Sac,
    table: &Table,
    progress: &Progress,
    cfg: &TrainConfig,
) -> Result<()> {
    let mut meta = sac.metadata();
    meta.insert("env".into(), cfg.env.clone());
    meta.insert("seed".into(), cfg.seed.to_string());
    meta.insert("progress".into(), serde_json::to_string(progress)?);
    checkpoint::save(&run.file(run_dir::CHECKPOINT), sac.named_tensors()?, meta)?;
    save_table(&run.file(run_dir::REPLAY), table)?;
    Ok(())
}

/// The replay table as tensors `obs`, `action`, `reward`, `next_obs`, `terminated`, `truncated`
/// (u8), oldest first, with its counters as metadata.
fn save_table(path: &Path, table: &Table) -> Result<()> {
    let c = table.contents();
    let n = c.len();
    let dev = Device::Cpu;
    let flags =
        |v: &[bool]| Tensor::from_vec(v.iter().map(|&b| b as u8).collect::<Vec<u8>>(), n, &dev);
    let tensors = vec![
        (
            "obs".to_string(),
            Tensor::from_slice(&c.obs, (n, c.obs_dim), &dev)?,
        ),
        (
            "action".to_string(),
            Tensor::from_slice(&c.action, (n, c.act_dim), &dev)?,
        ),
        (
            "reward".to_string(),
            Tensor::from_slice(&c.reward, n, &dev)?,
        ),
        (
            "next_obs".to_string(),
            Tensor::from_slice(&c.next_obs, (n, c.obs_dim), &dev)?,
        ),
        ("terminated".to_string(), flags(&c.terminated)?),
        ("truncated".to_string(), flags(&c.truncated)?),
    ];
    let mut meta = HashMap::new();
    meta.insert("inserted".into(), table.inserted().to_string());
    meta.insert("sampled".into(), table.sampled().to_string());
    checkpoint::save(path, tensors, meta)?;
    Ok(())
}

fn load_table(path: &Path, table: &mut Table) -> Result<()> {
    let (t, meta) = checkpoint::load(path, &Device::Cpu)?;
    let get = |k: &str| {
        t.get(k)
            .ok_or_else(|| TrainError::Invalid(format!("replay file has no {k}")))
    };
    let f32s = |k: &str| -> Result<Vec<f32>> { Ok(get(k)?.flatten_all()?.to_vec1::<f32>()?) };
    let flags = |k: &str| -> Result<Vec<bool>> {
        Ok(get(k)?
            .to_vec1::<u8>()?
            .into_iter()
            .map(|b| b != 0)
            .collect())
    };
    let spec = table.spec();
    let reward = f32s("reward")?;
    let n = reward.len();
    let batch = Batch {
        obs_dim: spec.obs_dim,
        act_dim: spec.act_dim,
        obs: f32s("obs")?,
        action: f32s("action")?,
        reward,
        next_obs: f32s("next_obs")?,
        terminated: flags("terminated")?,
        truncated: flags("truncated")?,
        actor_id: vec![0; n],
        episode_id: vec![0; n],
        policy_version: vec![0; n],
        weights: Vec::new(),
    };
    table.insert(&batch)?;
    let num = |k: &str| meta.get(k).and_then(|v| v.parse().ok()).unwrap_or(0);
    table.set_counters(num("inserted"), num("sampled"));
    Ok(())
}
