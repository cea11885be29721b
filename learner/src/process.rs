//! The learner process (`maxent learner`): samples batches from the replay service (prefetched
//! on a thread, so sampling overlaps the update), relabels them with inverse RL's reward network
//! when there is one, runs SAC updates, broadcasts the policy every K updates with a rising
//! version, evaluates the deterministic policy every so often, checkpoints, and on restart
//! resumes from its checkpoint: the update counter continues from the last checkpoint, never
//! from zero. The replay's rate limiter (samples per insert) keeps updates per env step fixed
//! however many actors run.
//!
//! [`LearnerConfig`] holds every knob with its default (it is also the `maxent learner` flags);
//! [`run`] is the process.

use crate::curve::LearningCurve;
use crate::eval::{eval_seed, EvalError, EvalResult, Evaluator};
use crate::prefetch::{Prefetch, PrefetchError};
use crate::publish::{Outlets, PublishError};
use crate::run_dir::{self, RunDir};
use crate::server::{state, LearnerHandle, LearnerServer, ServerError};
use crate::tensorboard::EventWriter;
use candle_core::Device;
use maxent_core::irl::adversarial::{RewardError, RewardNet};
use maxent_core::rng::{resume_seed, Rng};
use maxent_core::sac::{checkpoint, Sac, SacError};
use maxent_proto::client::{ClientError, ReplayClient};
use maxent_proto::metrics::{Counter, Gauge, Histogram, Metrics};
use maxent_proto::stop::Stop;
use maxent_proto::weights::{WeightSource, WeightSourceError};
use serde::Serialize;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Every knob of the learner, with its default.
#[derive(clap::Args, Clone, Debug, Serialize)]
pub struct LearnerConfig {
    /// Replay service URL: shm://NAME or http://HOST:PORT.
    #[arg(long)]
    pub replay: String,
    /// Replay table to sample from.
    #[arg(long, default_value = "replay")]
    pub table: String,
    /// Shm name to publish policy weights on (actors pass shm://NAME to --weights); the same
    /// flag as the reward learner's. `--weights` is its old name.
    #[arg(long, visible_alias = "weights")]
    pub publish: Option<String>,
    /// The environment (sizes the networks; evaluation runs on it): a built-in id, gym:ID (a
    /// Python env host this learner starts, see --python) or grpc://HOST:PORT/ID.
    #[arg(long, default_value = "Pendulum-v1")]
    pub env: String,
    /// Stop after this many updates in total (a resumed learner counts those before the
    /// restart).
    #[arg(long, default_value_t = 20_000)]
    pub updates: u64,
    /// Updates between weight broadcasts.
    #[arg(long, default_value_t = 50)]
    pub publish_every: u64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Run directory for metrics and the checkpoint; a checkpoint already there is resumed
    /// (default: runs/learner-ENV-sSEED).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Start from fresh networks even if --out holds a checkpoint (which is overwritten).
    #[arg(long)]
    pub fresh: bool,
    /// Updates between checkpoints (the last one is always written). A restarted learner
    /// loses at most this many updates.
    #[arg(long, default_value_t = 1000)]
    pub checkpoint_every: u64,
    /// Updates between evaluations during training (default: a tenth of --updates).
    #[arg(long)]
    pub eval_every: Option<u64>,
    /// A TOML preset file (see deploy/presets/) for the SAC hyperparameters, instead of the
    /// embedded one for --env (or the generic default).
    #[arg(long)]
    pub preset: Option<PathBuf>,
    /// Evaluate at updates k·eval_every − this (k ≥ 1): `maxent up` passes its warm-up, so
    /// that with one update per env step the evaluations fall on multiples of eval_every env
    /// steps.
    #[arg(long, default_value_t = 0, hide = true)]
    pub eval_offset: u64,
    /// Deterministic evaluation episodes (periodic and final).
    #[arg(long, default_value_t = 10)]
    pub eval_episodes: usize,
    /// Give up when the replay service has returned nothing for this many seconds.
    #[arg(long, default_value_t = 300)]
    pub replay_timeout: u64,
    /// Serve PolicyService (spec, weight stream, Act) and LearnerService (info, for `maxent
    /// status`) over gRPC on this address, e.g. 127.0.0.1:7071. Actors on other hosts pass
    /// --weights http://HOST:PORT.
    #[arg(long)]
    pub listen: Option<SocketAddr>,
    /// Prometheus metrics endpoint (updates, policy lag, sample waits, eval return).
    #[arg(long)]
    pub metrics_listen: Option<SocketAddr>,
    /// Serve --listen's services on this Unix domain socket too (`unix:PATH` for clients on
    /// this host: less kernel time per Act call than loopback TCP). Plaintext, guarded by the
    /// file's permissions (owner and group); the token, if any, is still required.
    #[arg(long, requires = "listen")]
    pub uds: Option<std::path::PathBuf>,
    /// TLS and the bearer token of --listen's server.
    #[command(flatten)]
    pub security: crate::server::SecurityFlags,
    /// After the last update, go on serving the final policy over gRPC (and shm) until SIGINT
    /// or SIGTERM instead of exiting: for deployments where clients query the trained policy.
    #[arg(long, requires = "listen")]
    pub keep_serving: bool,
    /// The update's threads: `--parallel-critics [auto|on|off]` and `--overlap-policy
    /// [auto|on|off]`, `auto` by default (two threads where this process may use two CPUs).
    #[command(flatten)]
    #[serde(flatten)]
    pub threads: crate::threads::ParallelCritics,
    /// Inverse RL: the reward learner's network (shm://NAME or http://HOST:PORT of `maxent
    /// reward`, or file://PATH for a frozen one: reward transfer). Every sampled batch is relabeled with its latest version before the update;
    /// the rewards stored in replay are never used, and training waits for the first version.
    /// Empty: none.
    #[arg(long, env = "MAXENT_REWARD")]
    pub reward: Option<String>,
    /// Override the preset's temperature: `auto`, `auto_INIT` or a fixed number (`up --irl`
    /// passes 1, AIRL's objective; see ARCHITECTURE.md).
    #[arg(long)]
    pub ent_coef: Option<maxent_core::sac::EntCoef>,
    /// Prioritized replay (a replay table with the prioritized sampler): the importance-sampling
    /// exponent β at the first update, annealed linearly to 1 at --updates and sent to replay
    /// with the priority updates (Schaul et al. 2016). 0: leave the table's β as configured.
    #[arg(long, default_value_t = 0.4)]
    pub per_beta_start: f64,
}

/// Prioritized replay's β after `done` of `target` updates: `start` annealed linearly to 1;
/// `None` when annealing is off (`start` 0) or there is no target.
pub fn per_beta(start: f64, done: u64, target: u64) -> Option<f64> {
    if start <= 0.0 || target == 0 {
        return None;
    }
    let frac = (done as f64 / target as f64).min(1.0);
    Some((start + (1.0 - start) * frac).min(1.0))
}

/// Consecutive skipped updates after which the learner gives up: the weights (and so the
/// critics' outputs) are finite, so a run of non-finite batches this long means the data or
/// the values diverged, and the error says so rather than spinning.
const MAX_SKIPPED_IN_A_ROW: u64 = 1000;

/// What a finished learner reports (the last line of `maxent learner --json`).
#[derive(Clone, Debug, Serialize)]
pub struct LearnerSummary {
    pub env: String,
    pub updates: u64,
    pub seed: u64,
    pub eval_return_mean: f64,
    pub eval_return_std: f64,
    pub updates_per_s: f64,
    pub resumed_at: u64,
    pub env_steps: Option<u64>,
    pub reward_version: Option<u64>,
    /// Updates skipped by the non-finite guard (see `UpdateStats::skipped`).
    pub skipped_updates: u64,
    pub wall_s: f64,
    pub run_dir: String,
}

/// A finished learner: its summary, and its outlets (the gRPC server and the shm broadcast),
/// which go on serving the final policy for as long as this is kept (`--keep-serving`).
pub struct Finished {
    pub summary: LearnerSummary,
    pub outlets: Outlets,
}

/// Why the learner stopped early.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    #[error("{0}")]
    Invalid(String),
    #[error(transparent)]
    Env(#[from] maxent_core::env::EnvError),
    #[error("preset: {0}")]
    Preset(#[from] crate::preset::PresetError),
    #[error(transparent)]
    Sac(#[from] SacError),
    #[error("run directory {path}: {source}")]
    RunDir {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error("resuming from {path}: {source}")]
    Resume { path: PathBuf, source: SacError },
    #[error("{path} was trained on {trained}, not {env}; pass --fresh or another --out")]
    OtherEnv {
        path: PathBuf,
        trained: String,
        env: String,
    },
    #[error("starting the learner's gRPC server: {0}")]
    Server(#[from] ServerError),
    #[error("the learner's gRPC security: {0}")]
    Security(#[from] maxent_proto::serving::SecurityError),
    #[error(transparent)]
    Publish(#[from] PublishError),
    #[error(transparent)]
    Replay(#[from] ClientError),
    #[error(transparent)]
    Prefetch(#[from] PrefetchError),
    #[error(
        "{count} updates in a row were skipped for non-finite values (last: {stage}) at update \
         {updates}: training diverged; the last checkpoint holds the last finite weights (try a \
         lower learning rate)"
    )]
    Diverged {
        count: u64,
        stage: &'static str,
        updates: u64,
    },
    #[error("weights: {0}")]
    Weights(#[from] WeightSourceError),
    #[error("reward network version {version}: {source}")]
    Reward { version: u64, source: RewardError },
    #[error(transparent)]
    RewardNet(#[from] RewardError),
    #[error(
        "the reward network is for ({got_obs}, {got_act}) transitions, {env} has ({obs}, {act})"
    )]
    RewardShape {
        got_obs: usize,
        got_act: usize,
        env: String,
        obs: usize,
        act: usize,
    },
    #[error("no reward network from {url} for {secs} s")]
    NoReward { url: String, secs: u64 },
    #[error(transparent)]
    Eval(#[from] EvalError),
    #[error(
        "stopped by a signal at {updates} updates; checkpoint saved in {dir}, a restart resumes"
    )]
    Stopped { updates: u64, dir: PathBuf },
}

/// The learner's Prometheus metrics.
struct LearnerMetrics {
    updates: Counter,
    updates_per_s: Gauge,
    version: Gauge,
    lag: Histogram,
    wait: Histogram,
    eval: Gauge,
    env_steps: Gauge,
    insert_lag: Gauge,
    skipped: Counter,
}

impl LearnerMetrics {
    fn new(m: &Metrics) -> Self {
        Self {
            updates: m.counter("maxent_learner_updates_total", "SAC updates done."),
            updates_per_s: m.gauge(
                "maxent_learner_updates_per_second",
                "Updates per second of update time since this process started.",
            ),
            version: m.gauge(
                "maxent_learner_policy_version",
                "The last policy version broadcast.",
            ),
            lag: m.histogram(
                "maxent_learner_sampled_age_updates",
                "Per sampled transition: the learner's updates minus the policy version that \
                 acted (the age of the data, which grows with the replay buffer).",
                &[
                    0.0, 10.0, 25.0, 50.0, 100.0, 250.0, 500.0, 1000.0, 2500.0, 5000.0, 10000.0,
                ],
            ),
            wait: m.histogram(
                "maxent_learner_sample_wait_seconds",
                "Time the update loop waited for a batch (rate limiter waits and replay outages).",
                &[1e-4, 1e-3, 1e-2, 0.1, 1.0, 10.0],
            ),
            eval: m.gauge(
                "maxent_learner_eval_return",
                "Mean return of the last deterministic evaluation.",
            ),
            env_steps: m.gauge(
                "maxent_learner_env_steps",
                "Transitions inserted into the replay table (env steps), as last seen.",
            ),
            insert_lag: m.gauge(
                "maxent_learner_policy_lag_updates",
                "How many updates old the acting policy was when transitions were inserted \
                 (replay's insert_policy_lag_mean, over its last 1000 inserts).",
            ),
            skipped: m.counter(
                "maxent_learner_skipped_updates_total",
                "Updates skipped because a loss or an input was NaN or infinite (nothing of \
                 them reached the weights).",
            ),
        }
    }
}

/// Eval points (step, mean, std) already in `metrics.jsonl` (a resumed learner's curve starts
/// with them).
fn past_evals(path: &Path) -> Vec<(u64, f64, f64)> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|r| r["kind"] == "eval")
        .filter_map(|r| {
            Some((
                r["step"].as_u64()?,
                r["eval_return_mean"].as_f64()?,
                r["eval_return_std"].as_f64().unwrap_or(0.0),
            ))
        })
        .collect()
}

/// The replay table's info: env steps (its inserted count), the actors' training episodes,
/// the insert-time policy lag.
fn table_info(c: &mut ReplayClient, table: &str) -> Option<maxent_proto::v1::TableInfo> {
    c.info(Duration::from_secs(1))
        .ok()?
        .tables
        .into_iter()
        .find(|t| t.name == table)
}

/// Inverse RL's reward network, followed by URL.
struct RewardFeed {
    url: String,
    source: WeightSource,
    latest: Option<(u64, RewardNet)>,
    waiting_since: Instant,
}

impl RewardFeed {
    /// Takes a newer network if one came; checks it fits the agent.
    fn poll(&mut self, sac: &Sac, env: &str) -> Result<(), LearnerError> {
        if let Some((v, bytes)) = self.source.latest()? {
            let (net, _) = RewardNet::from_bytes(&bytes)
                .map_err(|source| LearnerError::Reward { version: v, source })?;
            if (net.obs_dim(), net.act_dim()) != (sac.obs_dim(), sac.act_dim()) {
                return Err(LearnerError::RewardShape {
                    got_obs: net.obs_dim(),
                    got_act: net.act_dim(),
                    env: env.to_string(),
                    obs: sac.obs_dim(),
                    act: sac.act_dim(),
                });
            }
            if self.latest.is_none() {
                tracing::info!("first reward network: version {v} from {}", self.url);
            }
            self.latest = Some((v, net));
        }
        Ok(())
    }
}

/// Runs the learner until `cfg.updates` updates (then evaluates and returns its summary), or
/// until `stop` is requested (then checkpoints and returns [`LearnerError::Stopped`]).
pub fn run(cfg: &LearnerConfig, stop: &Stop) -> Result<Finished, LearnerError> {
    let t0 = Instant::now();
    // The env gives the spaces (a remote one is opened here, and kept for the evaluations).
    let mut evaluator = Evaluator::new(&cfg.env, cfg.eval_episodes);
    let (obs_space, act_space) = evaluator.spaces()?;
    let sac_cfg = match &cfg.preset {
        Some(path) => crate::preset::read(path)?.sac,
        None => crate::preset::sac_for_spaces(&cfg.env, &act_space)?,
    };
    let mut sac_cfg = sac_cfg;
    if !(0.0..=1.0).contains(&cfg.per_beta_start) {
        return Err(LearnerError::Invalid(format!(
            "--per-beta-start {} is not in [0, 1]",
            cfg.per_beta_start
        )));
    }
    if let Some(e) = cfg.ent_coef {
        sac_cfg.ent_coef = e;
    }
    let batch = sac_cfg.batch_size;
    let mut rng = Rng::seed(cfg.seed);
    let mut sac = Sac::new(
        sac_cfg,
        &obs_space,
        &act_space,
        &mut rng.fork(2),
        &Device::Cpu,
    )?;
    let overlap = cfg.threads.overlap().map_err(LearnerError::Invalid)?;
    let parallel = cfg.threads.resolve();
    sac.set_parallel(parallel);
    sac.set_overlap(overlap);
    tracing::info!(
        parallel_critics = parallel,
        overlap_policy = overlap,
        "update threads"
    );
    let dir = cfg
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/learner-{}-s{}", cfg.env, cfg.seed)));
    let mut run = RunDir::open(&dir).map_err(|source| LearnerError::RunDir {
        path: dir.clone(),
        source,
    })?;
    let ckpt = run.file(run_dir::CHECKPOINT);
    if ckpt.exists() && !cfg.fresh {
        let (tensors, meta) =
            checkpoint::load(&ckpt, &Device::Cpu).map_err(|source| LearnerError::Resume {
                path: ckpt.clone(),
                source,
            })?;
        if let Some(e) = meta.get("env").filter(|e| **e != cfg.env) {
            return Err(LearnerError::OtherEnv {
                path: ckpt,
                trained: e.clone(),
                env: cfg.env.clone(),
            });
        }
        sac.load_state(&tensors, &meta)?;
        // A resumed learner draws from a stream fixed by the seed and the update it resumed at.
        rng = Rng::seed(resume_seed(cfg.seed, sac.updates()));
        tracing::info!(updates = sac.updates(), "resumed from {}", ckpt.display());
        run.log(&serde_json::json!({
            "kind": "resume", "updates": sac.updates(), "wall_s": t0.elapsed().as_secs_f64(),
        }))?;
    }
    let resumed_at = sac.updates();
    let server: Option<LearnerHandle> = match cfg.listen {
        Some(addr) => {
            let spec = maxent_proto::weights_grpc::policy_spec(&cfg.env, &obs_space, &act_space);
            let opts = crate::server::ServerOptions {
                security: cfg.security.security()?,
                uds: cfg.uds.clone(),
                ..Default::default()
            };
            let h = LearnerServer::start_training(addr, spec, opts, cfg.updates, resumed_at)?;
            tracing::info!("learner gRPC at {}", h.url());
            if let Some(u) = h.uds_url() {
                tracing::info!("learner gRPC at {u}");
            }
            Some(h)
        }
        None => None,
    };
    let metrics = Metrics::new();
    let m = LearnerMetrics::new(&metrics);
    m.updates.inc_by(resumed_at);
    if let Some(addr) = cfg.metrics_listen {
        let bound = metrics.serve(addr)?;
        tracing::info!("metrics at http://{bound}/metrics");
    }
    let mut tb = EventWriter::create(&dir)?;
    let mut curve = LearningCurve::default();
    for (step, mean, std) in past_evals(&run.file(run_dir::METRICS)) {
        curve.push_eval(step, mean, std);
    }
    let mut env_steps: Option<u64> = None;
    let prefetch = Prefetch::start(&cfg.replay, &cfg.table, batch)?;
    let mut info_client = ReplayClient::connect(&cfg.replay)?;
    let mut outlets = Outlets::new(cfg.publish.as_deref(), server.clone(), None)?;
    let save = |sac: &Sac| -> Result<(), LearnerError> {
        let mut meta = sac.metadata();
        meta.insert("env".into(), cfg.env.clone());
        Ok(checkpoint::save(&ckpt, sac.named_tensors()?, meta)?)
    };
    let eval_seed = eval_seed(cfg.seed);
    let eval_every = cfg.eval_every.unwrap_or((cfg.updates / 10).max(1)).max(1);
    // The first k·eval_every − offset past where we are.
    let next_eval_after = |u: u64| {
        let k = (u + cfg.eval_offset) / eval_every + 1;
        (k * eval_every).saturating_sub(cfg.eval_offset).max(1)
    };
    let mut next_eval = next_eval_after(sac.updates());
    let ck_every = cfg.checkpoint_every.max(1);
    let mut next_ckpt = (sac.updates() / ck_every + 1) * ck_every;
    let replay_timeout = Duration::from_secs(cfg.replay_timeout.max(1));
    let mut update_time = 0.0;
    let mut last_report = Instant::now();
    let mut last_eval: Option<f64> = None;
    let mut published = 0u64;
    let (mut skipped, mut skipped_in_a_row) = (0u64, 0u64);
    // The β last sent to a prioritized table.
    let mut last_beta: Option<f64> = None;
    // Env steps per second from replay's inserted count, since this process first saw it.
    let mut first_seen: Option<(u64, Instant)> = None;
    let mut fps = 0.0;
    let mut episodes_plotted = 0u64;
    let mut reward = match cfg.reward.as_deref().filter(|u| !u.is_empty()) {
        Some(url) => Some(RewardFeed {
            url: url.to_string(),
            source: WeightSource::connect(url)?,
            latest: None,
            waiting_since: Instant::now(),
        }),
        None => None,
    };
    while sac.updates() < cfg.updates {
        if stop.requested() {
            save(&sac)?;
            return Err(LearnerError::Stopped {
                updates: sac.updates(),
                dir,
            });
        }
        if let Some(feed) = reward.as_mut() {
            feed.poll(&sac, &cfg.env)?;
            if feed.latest.is_none() {
                if feed.waiting_since.elapsed() > replay_timeout {
                    return Err(LearnerError::NoReward {
                        url: feed.url.clone(),
                        secs: replay_timeout.as_secs(),
                    });
                }
                if let Some(h) = &server {
                    h.set_state(state::WAITING_FOR_REWARD);
                }
                std::thread::sleep(Duration::from_millis(20));
                continue;
            }
            feed.waiting_since = Instant::now();
        }
        let tw = Instant::now();
        let mut s = match prefetch.next(replay_timeout, stop) {
            Ok(s) => s,
            // The check above saves the checkpoint and stops.
            Err(PrefetchError::Stopped) => continue,
            Err(e) => return Err(e.into()),
        };
        if let Some((_, net)) = reward.as_ref().and_then(|f| f.latest.as_ref()) {
            net.relabel(&mut s.batch)?;
        }
        let tu = Instant::now();
        m.wait.observe(tu.duration_since(tw).as_secs_f64());
        let stats = sac.update(&s.batch, &mut rng)?;
        update_time += tu.elapsed().as_secs_f64();
        if let Some(stage) = stats.skipped {
            skipped += 1;
            skipped_in_a_row += 1;
            m.skipped.inc();
            if skipped.is_power_of_two() {
                tracing::warn!(
                    stage,
                    skipped,
                    updates = sac.updates(),
                    "update skipped: a non-finite {stage} (the weights are unchanged)"
                );
            }
            if skipped_in_a_row >= MAX_SKIPPED_IN_A_ROW {
                return Err(LearnerError::Diverged {
                    count: skipped_in_a_row,
                    stage,
                    updates: sac.updates(),
                });
            }
            continue;
        }
        skipped_in_a_row = 0;
        // Prioritized replay (the table sent importance weights): |TD| back as priorities,
        // and β on its schedule whenever it has moved by 0.001 (or reached 1).
        if !s.batch.weights.is_empty() {
            let prios = sac.td_errors().iter().map(|&d| d as f64).collect();
            let beta = per_beta(cfg.per_beta_start, sac.updates(), cfg.updates);
            let send = beta.filter(|b| {
                last_beta.is_none_or(|l: f64| (b - l).abs() >= 1e-3 || (*b == 1.0 && l != 1.0))
            });
            if send.is_some() {
                last_beta = send;
            }
            prefetch.update_priorities(std::mem::take(&mut s.keys), prios, send);
        }
        let updates = sac.updates();
        m.updates.inc();
        for &v in &s.batch.policy_version {
            m.lag.observe(updates.saturating_sub(v) as f64);
        }
        if updates == resumed_at + 1 {
            if let Some(h) = &server {
                h.set_state(state::TRAINING);
            }
        }
        // Versions 1, 1 + K, 1 + 2K, …: actors get a policy after the first update (and at
        // once after a restart).
        let due = (updates - 1) % cfg.publish_every.max(1) == 0 || updates == resumed_at + 1;
        if due {
            published = publish(&mut outlets, &sac, &m)?;
        }
        if updates >= next_ckpt && updates < cfg.updates {
            next_ckpt += ck_every;
            save(&sac)?;
        }
        if updates >= next_eval && updates < cfg.updates {
            next_eval = next_eval_after(updates);
            if let Some(h) = &server {
                h.set_state(state::EVALUATING);
            }
            let r = evaluator.evaluate(&sac, eval_seed)?;
            last_eval = Some(r.mean);
            m.eval.set(r.mean);
            let mut out = EvalOutputs {
                run: &mut run,
                tb: &mut tb,
                curve: &mut curve,
                replay: &mut info_client,
            };
            out.record(cfg, &mut env_steps, updates, &r, false, t0)?;
            if let Some(h) = &server {
                h.update_info(|i| i.last_eval_return = Some(r.mean));
                h.set_state(state::TRAINING);
            }
        }
        if last_report.elapsed() >= Duration::from_secs(2) {
            last_report = Instant::now();
            let ups = (updates - resumed_at) as f64 / update_time.max(1e-9);
            let info = table_info(&mut info_client, &cfg.table);
            if let Some(t) = &info {
                env_steps = Some(t.inserted);
                m.env_steps.set(t.inserted as f64);
                m.insert_lag.set(t.insert_policy_lag_mean);
                let first = *first_seen.get_or_insert((t.inserted, Instant::now()));
                fps = (t.inserted - first.0.min(t.inserted)) as f64
                    / first.1.elapsed().as_secs_f64().max(1e-9);
            }
            let lag = info.as_ref().map_or(0.0, |t| t.insert_policy_lag_mean);
            m.updates_per_s.set(ups);
            if let Some(h) = &server {
                h.update_info(|i| {
                    i.updates = updates;
                    i.updates_per_s = ups;
                    i.policy_lag_mean = lag;
                    i.env_steps_sampled = updates * batch as u64;
                });
            }
            let step = env_steps.unwrap_or(updates);
            let mut tags = vec![
                ("train/critic_loss", stats.critic_loss),
                ("train/actor_loss", stats.actor_loss),
                ("train/ent_coef", stats.alpha),
                ("train/ent_coef_loss", stats.alpha_loss),
                ("train/entropy", stats.entropy),
                ("train/n_updates", updates as f64),
                ("train/updates_per_s", ups),
                ("train/policy_lag_mean", lag),
                ("time/fps", fps),
            ];
            // The actors' training episodes, as replay saw them inserted.
            if let Some(t) = info.as_ref().filter(|t| t.episodes > 0) {
                tags.push(("rollout/ep_rew_mean", t.episode_return_mean));
                tags.push(("rollout/ep_len_mean", t.episode_length_mean));
                tags.push(("time/episodes", t.episodes as f64));
                // Under a learned reward the actors hide the env's reward (replay holds 0s):
                // such a line would say nothing, so the curve shows the evaluations alone.
                if t.episodes > episodes_plotted && reward.is_none() {
                    episodes_plotted = t.episodes;
                    curve.push_train(step, t.episode_return_mean);
                }
            }
            for (tag, v) in tags {
                tb.scalar(tag, step as i64, v as f32)?;
            }
            tb.flush()?;
            let reward_version = reward.as_ref().and_then(|f| f.latest.as_ref()).map(|r| r.0);
            run.log(&serde_json::json!({
                "kind": "learner", "updates": updates, "critic_loss": stats.critic_loss,
                "actor_loss": stats.actor_loss, "alpha": stats.alpha,
                "updates_per_s": ups, "policy_lag_mean": lag, "last_eval": last_eval,
                "env_steps": env_steps, "reward_version": reward_version,
                "wall_s": t0.elapsed().as_secs_f64(),
            }))?;
            tracing::info!(
                updates,
                updates_per_s = ups,
                alpha = stats.alpha,
                policy_lag = lag,
                "learner"
            );
        }
    }
    save(&sac)?;
    // The final policy reaches actors and clients even off the publish schedule.
    if published < sac.updates() {
        publish(&mut outlets, &sac, &m)?;
    }
    if let Some(h) = &server {
        h.set_state(state::EVALUATING);
    }
    let r = evaluator.evaluate(&sac, eval_seed)?;
    let mut out = EvalOutputs {
        run: &mut run,
        tb: &mut tb,
        curve: &mut curve,
        replay: &mut info_client,
    };
    out.record(cfg, &mut env_steps, sac.updates(), &r, true, t0)?;
    if let Some(h) = &server {
        h.update_info(|i| {
            i.updates = sac.updates();
            i.last_eval_return = Some(r.mean);
        });
        h.set_state(state::DONE);
    }
    let summary = LearnerSummary {
        env: cfg.env.clone(),
        updates: sac.updates(),
        seed: cfg.seed,
        eval_return_mean: r.mean,
        eval_return_std: r.std,
        updates_per_s: (sac.updates() - resumed_at) as f64 / update_time.max(1e-9),
        resumed_at,
        env_steps,
        reward_version: reward.as_ref().and_then(|f| f.latest.as_ref()).map(|r| r.0),
        skipped_updates: skipped,
        wall_s: t0.elapsed().as_secs_f64(),
        run_dir: dir.display().to_string(),
    };
    run.log(&serde_json::to_value(&summary).map_err(std::io::Error::other)?)?;
    Ok(Finished { summary, outlets })
}

/// After [`run`] with `--keep-serving`: the server stays up (with the final policy) until
/// `stop`. The caller keeps the process alive; this only waits.
pub fn serve_until(stop: &Stop) {
    tracing::info!("training done; serving the policy until SIGINT/SIGTERM");
    while !stop.sleep(Duration::from_millis(200)) {}
}

/// Publishes the policy as version = its update count (a no-op without outlets); returns the
/// version.
fn publish(outlets: &mut Outlets, sac: &Sac, m: &LearnerMetrics) -> Result<u64, LearnerError> {
    if !outlets.is_empty() {
        outlets.publish(sac.updates(), sac.policy_bytes()?)?;
        m.version.set(sac.updates() as f64);
    }
    Ok(sac.updates())
}

/// Where an evaluation goes: metrics.jsonl, TensorBoard, the curve (and its PNG); `replay`
/// gives the env step it is recorded at.
struct EvalOutputs<'a> {
    run: &'a mut RunDir,
    tb: &'a mut EventWriter,
    curve: &'a mut LearningCurve,
    replay: &'a mut ReplayClient,
}

impl EvalOutputs<'_> {
    /// Records `r`, at replay's env step count when it answers (else the last one seen, else
    /// the update count), and rewrites `learning_curve.png`.
    fn record(
        &mut self,
        cfg: &LearnerConfig,
        env_steps: &mut Option<u64>,
        updates: u64,
        r: &EvalResult,
        last: bool,
        t0: Instant,
    ) -> Result<(), LearnerError> {
        *env_steps = table_info(self.replay, &cfg.table)
            .map(|t| t.inserted)
            .or(*env_steps);
        self.run.log(&serde_json::json!({
            "kind": "eval", "step": *env_steps, "updates": updates,
            "eval_return_mean": r.mean, "eval_return_std": r.std,
            "eval_length_mean": r.mean_length, "final": last,
            "wall_s": t0.elapsed().as_secs_f64(),
            "unix_s": std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0.0, |d| d.as_secs_f64()),
        }))?;
        let step = env_steps.unwrap_or(updates);
        self.tb
            .scalar("eval/mean_reward", step as i64, r.mean as f32)?;
        self.tb
            .scalar("eval/std_reward", step as i64, r.std as f32)?;
        self.tb
            .scalar("eval/mean_ep_length", step as i64, r.mean_length as f32)?;
        self.tb.flush()?;
        self.curve.push_eval(step, r.mean, r.std);
        curve_png(self.curve, self.run, &cfg.env);
        Ok(())
    }
}

/// Rewrites `learning_curve.png`; a plotting failure is logged, not fatal.
fn curve_png(curve: &LearningCurve, run: &RunDir, env: &str) {
    if let Err(e) = curve.write(&run.file("learning_curve.png"), env) {
        tracing::warn!("learning curve: {e:#}");
    }
}

#[cfg(test)]
mod tests {
    use super::{per_beta, LearnerConfig, LearnerError};
    use crate::threads::Toggle;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        cfg: LearnerConfig,
    }

    fn parse(args: &[&str]) -> LearnerConfig {
        let mut all = vec!["learner", "--replay", "http://127.0.0.1:1"];
        all.extend_from_slice(args);
        Cli::try_parse_from(all).unwrap().cfg
    }

    /// `maxent learner` alone (compose, Kubernetes) gets `auto` threads like `train` and `up`;
    /// the plain flags `up` used to pass still mean `on`, and the config serializes the flags
    /// as given.
    #[test]
    fn update_threads_default_to_auto_and_plain_flags_mean_on() {
        let c = parse(&[]);
        assert_eq!(c.threads.when, Toggle::Auto);
        assert_eq!(c.threads.overlap_policy, Toggle::Auto);
        let c = parse(&["--parallel-critics", "--overlap-policy"]);
        assert_eq!(c.threads.when, Toggle::On);
        assert_eq!(c.threads.overlap(), Ok(true));
        let c = parse(&["--parallel-critics", "off", "--overlap-policy", "off"]);
        assert_eq!(c.threads.overlap(), Ok(false));
        let json = serde_json::to_value(parse(&["--parallel-critics", "off"])).unwrap();
        assert_eq!(json["parallel_critics"], "off");
        assert_eq!(json["overlap_policy"], "auto");
    }

    /// Asking for the overlap with the critics on one thread stops the learner before it
    /// connects to anything (the replay address here has nothing behind it).
    #[test]
    fn overlap_without_two_critic_threads_is_refused() {
        let c = parse(&["--parallel-critics", "off", "--overlap-policy", "on"]);
        match super::run(&c, &maxent_proto::stop::Stop::new()) {
            Err(LearnerError::Invalid(why)) => {
                assert!(why.contains("--overlap-policy on"), "{why}")
            }
            Err(e) => panic!("expected Invalid, got {e}"),
            Ok(_) => panic!("the learner ran"),
        }
    }

    #[test]
    fn per_beta_anneals_linearly_to_one_and_stays() {
        assert_eq!(per_beta(0.4, 0, 1000), Some(0.4));
        assert!((per_beta(0.4, 500, 1000).unwrap() - 0.7).abs() < 1e-12);
        assert_eq!(per_beta(0.4, 1000, 1000), Some(1.0));
        assert_eq!(per_beta(0.4, 5000, 1000), Some(1.0));
        assert_eq!(per_beta(0.0, 10, 1000), None);
        assert_eq!(per_beta(0.4, 10, 0), None);
    }
}
