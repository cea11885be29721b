//! `maxent learner`: samples batches from the replay service (prefetched on a thread, so
//! sampling overlaps the update), runs SAC updates, broadcasts the policy to actors every K
//! updates with a rising version, evaluates the deterministic policy every so often,
//! checkpoints, and on restart resumes from its checkpoint: the update counter continues from
//! the last checkpoint, never from zero. The replay's rate limiter (samples per insert) keeps
//! updates per env step fixed however many actors run.

use anyhow::{bail, Context, Result};
use candle_core::Device;
use maxent_core::irl::adversarial::RewardNet;
use maxent_core::rng::Rng;
use maxent_core::sac::{checkpoint, Sac};
use maxent_learner::server::{state, LearnerHandle, LearnerServer};
use maxent_learner::tensorboard::EventWriter;
use maxent_learner::{evaluate, preset, run_dir, RunDir};
use maxent_proto::client::{ReplayClient, SampledBatch};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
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
    /// Stop after this many updates in total (a resumed learner counts those before the
    /// restart).
    #[arg(long, default_value_t = 20_000)]
    pub updates: u64,
    /// Updates between weight broadcasts.
    #[arg(long, default_value_t = 50)]
    pub publish_every: u64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Run directory for metrics and the checkpoint; a checkpoint already there is resumed.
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
    /// Deterministic evaluation episodes (periodic and final).
    #[arg(long, default_value_t = 10)]
    pub eval_episodes: usize,
    /// Give up when the replay service has returned nothing for this many seconds.
    #[arg(long, default_value_t = 300)]
    pub replay_timeout: u64,
    /// Serve PolicyService (spec, weight stream) and LearnerService (info, for `maxent
    /// status`) over gRPC on this address, e.g. 127.0.0.1:7071. Actors on other hosts pass
    /// --weights http://HOST:PORT.
    #[arg(long)]
    pub listen: Option<SocketAddr>,
    /// Prometheus metrics endpoint (updates, policy lag histogram, sample waits, eval return).
    #[arg(long)]
    pub metrics_listen: Option<SocketAddr>,
    /// After the last update, go on serving the final policy over gRPC (and shm) until SIGINT
    /// or SIGTERM instead of exiting: for deployments where clients query the trained policy.
    #[arg(long, requires = "listen")]
    pub keep_serving: bool,
    /// Run the twin critics' work on two threads (identical results; faster only when a
    /// second core is free, as in `maxent up` where actors mostly wait on the rate limiter).
    #[arg(long)]
    pub parallel_critics: bool,
    /// Inverse RL: the reward learner's network (shm://NAME or http://HOST:PORT of `maxent
    /// reward`). Every sampled batch is relabeled with its latest version before the update;
    /// the rewards stored in replay are never used, and training waits for the first version.
    /// Unset: the MAXENT_REWARD environment variable, if set and not empty.
    #[arg(long)]
    pub reward: Option<String>,
    /// End with one JSON summary line.
    #[arg(long)]
    pub json: bool,
}

/// The learner's Prometheus metrics.
struct Metrics {
    updates: crate::metrics::Counter,
    updates_per_s: crate::metrics::Gauge,
    version: crate::metrics::Gauge,
    lag: crate::metrics::Histogram,
    wait: crate::metrics::Histogram,
    eval: crate::metrics::Gauge,
    env_steps: crate::metrics::Gauge,
}

impl Metrics {
    fn new(reg: &crate::metrics::Registry) -> Self {
        Self {
            updates: reg.counter("maxent_learner_updates_total", "SAC updates done."),
            updates_per_s: reg.gauge(
                "maxent_learner_updates_per_second",
                "Updates per second of update time since this process started.",
            ),
            version: reg.gauge(
                "maxent_learner_policy_version",
                "The last policy version broadcast.",
            ),
            lag: reg.histogram(
                "maxent_learner_policy_lag_updates",
                "Per sampled transition: the learner's updates minus the policy version that acted.",
                &[0.0, 10.0, 25.0, 50.0, 100.0, 250.0, 500.0, 1000.0, 2500.0, 5000.0, 10000.0],
            ),
            wait: reg.histogram(
                "maxent_learner_sample_wait_seconds",
                "Time the update loop waited for a batch (rate limiter waits and replay outages).",
                &[1e-4, 1e-3, 1e-2, 0.1, 1.0, 10.0],
            ),
            eval: reg.gauge(
                "maxent_learner_eval_return",
                "Mean return of the last deterministic evaluation.",
            ),
            env_steps: reg.gauge(
                "maxent_learner_env_steps",
                "Transitions inserted into the replay table (env steps), as last seen.",
            ),
        }
    }
}

/// Eval points already in `metrics.jsonl` (a resumed learner's curve starts with them).
fn past_evals(path: &Path) -> Vec<(u64, f64)> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|r| r["kind"] == "eval")
        .filter_map(|r| Some((r["step"].as_u64()?, r["eval_return_mean"].as_f64()?)))
        .collect()
}

/// Batches sampled on a background thread, two ahead of the update.
struct Prefetch {
    rx: mpsc::Receiver<SampledBatch>,
    last_error: Arc<Mutex<Option<String>>>,
}

impl Prefetch {
    fn start(url: &str, table: &str, batch: usize) -> Result<Self> {
        let (tx, rx) = mpsc::sync_channel(2);
        let last_error = Arc::new(Mutex::new(None));
        let (url, table, err) = (url.to_string(), table.to_string(), last_error.clone());
        // The client lives on its thread (an shm client is not Send); a connect error shows
        // up through `last_error` like any other.
        std::thread::Builder::new()
            .name("prefetch".into())
            .spawn(move || {
                let mut client = match ReplayClient::connect(&url) {
                    Ok(c) => c,
                    Err(e) => {
                        *err.lock().unwrap() = Some(e.to_string());
                        return;
                    }
                };
                loop {
                    match client.sample(&table, batch, Duration::from_secs(1)) {
                        Ok(s) => {
                            if tx.send(s).is_err() {
                                return; // the learner is done
                            }
                        }
                        Err(e) => {
                            // Waiting for data (rate limiter) or for a restarting service.
                            tracing::debug!("sample: {e}");
                            *err.lock().unwrap() = Some(e.to_string());
                            std::thread::sleep(Duration::from_millis(10));
                        }
                    }
                }
            })?;
        Ok(Self { rx, last_error })
    }

    /// The next batch; an error once nothing came for `timeout`.
    fn next(&self, timeout: Duration) -> Result<SampledBatch> {
        let t0 = Instant::now();
        loop {
            match self.rx.recv_timeout(Duration::from_millis(500)) {
                Ok(s) => return Ok(s),
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    bail!("replay client: {}", self.error())
                }
                Err(mpsc::RecvTimeoutError::Timeout) if t0.elapsed() >= timeout => bail!(
                    "no batch from replay for {} s (last error: {})",
                    timeout.as_secs(),
                    self.error()
                ),
                Err(mpsc::RecvTimeoutError::Timeout) if crate::signals::stop_requested() => {
                    bail!("stopped by a signal while waiting for replay")
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {}
            }
        }
    }

    fn error(&self) -> String {
        self.last_error
            .lock()
            .unwrap()
            .clone()
            .unwrap_or_else(|| "none".into())
    }
}

pub fn run(a: LearnerArgs) -> Result<()> {
    let t0 = Instant::now();
    crate::signals::install();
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
    sac.set_parallel(a.parallel_critics);
    let dir = a
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/learner-{}-s{}", a.env, a.seed)));
    let mut run = RunDir::open(&dir).with_context(|| format!("run dir {}", dir.display()))?;
    let ckpt = run.file(run_dir::CHECKPOINT);
    if ckpt.exists() && !a.fresh {
        let (tensors, meta) = checkpoint::load(&ckpt, &Device::Cpu)
            .with_context(|| format!("resuming from {}", ckpt.display()))?;
        if let Some(e) = meta.get("env").filter(|e| **e != a.env) {
            bail!(
                "{} was trained on {e}, not {}; pass --fresh or another --out",
                ckpt.display(),
                a.env
            );
        }
        sac.load_state(&tensors, &meta)?;
        // A resumed learner draws from a stream fixed by the seed and the update it resumed at.
        rng = Rng::seed(a.seed ^ sac.updates().wrapping_mul(0x9E37_79B9_7F4A_7C15));
        tracing::info!(updates = sac.updates(), "resumed from {}", ckpt.display());
        run.log(&serde_json::json!({
            "kind": "resume", "updates": sac.updates(), "wall_s": t0.elapsed().as_secs_f64(),
        }))?;
    }
    let resumed_at = sac.updates();
    let server: Option<LearnerHandle> = match a.listen {
        Some(addr) => {
            let spec = maxent_proto::weights_grpc::policy_spec(
                &a.env,
                &env.observation_space(),
                &env.action_space(),
            );
            let h =
                LearnerServer::start(addr, spec).context("starting the learner's gRPC server")?;
            h.update_info(|i| {
                i.env = a.env.clone();
                i.target_updates = a.updates;
                i.updates = resumed_at;
            });
            h.set_state(state::WAITING_FOR_DATA);
            tracing::info!("learner gRPC at {}", h.url());
            Some(h)
        }
        None => None,
    };
    let registry = crate::metrics::Registry::new();
    let m = Metrics::new(&registry);
    m.updates.inc_by(resumed_at);
    if let Some(addr) = a.metrics_listen {
        let bound = crate::metrics::serve(addr, registry.clone())?;
        tracing::info!("metrics at http://{bound}/metrics");
    }
    let mut tb = EventWriter::create(&dir)?;
    let mut curve = crate::curve::LearningCurve::default();
    for (step, ret) in past_evals(&run.file(run_dir::METRICS)) {
        curve.push_eval(step, ret);
    }
    let mut env_steps: Option<u64> = None;
    let prefetch = Prefetch::start(&a.replay, &a.table, batch)?;
    let mut info_client = ReplayClient::connect(&a.replay)?;
    let mut publisher = match &a.weights {
        Some(name) => Some(maxent_proto::weights::WeightPublisher::bind(name)?),
        None => None,
    };
    let save = |sac: &Sac| -> Result<()> {
        let mut meta = sac.metadata();
        meta.insert("env".into(), a.env.clone());
        Ok(checkpoint::save(&ckpt, sac.named_tensors()?, meta)?)
    };
    let eval_seed = a.seed.wrapping_add(1_000_003);
    let eval_every = a.eval_every.unwrap_or((a.updates / 10).max(1)).max(1);
    let mut next_eval = (sac.updates() / eval_every + 1) * eval_every;
    let ck_every = a.checkpoint_every.max(1);
    let mut next_ckpt = (sac.updates() / ck_every + 1) * ck_every;
    let replay_timeout = Duration::from_secs(a.replay_timeout.max(1));
    let mut update_time = 0.0;
    let mut last_report = Instant::now();
    let mut last_eval: Option<f64> = None;
    let mut published = 0u64;
    // An empty MAXENT_REWARD (compose without the irl profile) means none.
    let reward_url = a
        .reward
        .clone()
        .or_else(|| std::env::var("MAXENT_REWARD").ok())
        .filter(|u| !u.is_empty());
    let mut reward_sub = match &reward_url {
        Some(url) => Some(crate::actor_cmd::Weights::connect(url)?),
        None => None,
    };
    let mut reward: Option<(u64, RewardNet)> = None;
    let mut reward_wait = Instant::now();
    while sac.updates() < a.updates {
        if crate::signals::stop_requested() {
            save(&sac)?;
            bail!(
                "stopped by a signal at {} updates; checkpoint saved in {}, a restart resumes",
                sac.updates(),
                dir.display()
            );
        }
        if let Some(sub) = reward_sub.as_mut() {
            if let Some((v, bytes)) = sub.latest()? {
                let (net, _) = RewardNet::from_bytes(&bytes)
                    .with_context(|| format!("reward network version {v}"))?;
                if (net.obs_dim(), net.act_dim()) != (sac.obs_dim(), sac.act_dim()) {
                    bail!(
                        "the reward network is for ({}, {}) transitions, {} has ({}, {})",
                        net.obs_dim(),
                        net.act_dim(),
                        a.env,
                        sac.obs_dim(),
                        sac.act_dim()
                    );
                }
                if reward.is_none() {
                    tracing::info!(
                        "first reward network: version {v} from {}",
                        reward_url.as_deref().unwrap_or_default()
                    );
                }
                reward = Some((v, net));
            }
            if reward.is_none() {
                if reward_wait.elapsed() > replay_timeout {
                    bail!(
                        "no reward network from {} for {} s",
                        reward_url.as_deref().unwrap_or_default(),
                        replay_timeout.as_secs()
                    );
                }
                if let Some(h) = &server {
                    h.set_state(state::WAITING_FOR_REWARD);
                }
                std::thread::sleep(Duration::from_millis(20));
                continue;
            }
            reward_wait = Instant::now();
        }
        let tw = Instant::now();
        let mut s = match prefetch.next(replay_timeout) {
            Ok(s) => s,
            // The check above saves the checkpoint and stops.
            Err(_) if crate::signals::stop_requested() => continue,
            Err(e) => return Err(e),
        };
        if let Some((_, net)) = &reward {
            net.relabel(&mut s.batch)?;
        }
        let tu = Instant::now();
        m.wait.observe(tu.duration_since(tw).as_secs_f64());
        let stats = sac.update(&s.batch, &mut rng)?;
        update_time += tu.elapsed().as_secs_f64();
        let updates = sac.updates();
        m.updates.inc();
        m.lag.observe_all(
            s.batch
                .policy_version
                .iter()
                .map(|&v| updates.saturating_sub(v) as f64),
        );
        if updates == resumed_at + 1 {
            if let Some(h) = &server {
                h.set_state(state::TRAINING);
            }
        }
        // Versions 1, 1 + K, 1 + 2K, …: actors get a policy after the first update (and at
        // once after a restart).
        let due = (updates - 1) % a.publish_every.max(1) == 0 || updates == resumed_at + 1;
        if due {
            publish(&sac, &mut publisher, &server, &m)?;
            published = updates;
        }
        if updates >= next_ckpt && updates < a.updates {
            next_ckpt += ck_every;
            save(&sac)?;
        }
        if updates >= next_eval && updates < a.updates {
            next_eval += eval_every;
            if let Some(h) = &server {
                h.set_state(state::EVALUATING);
            }
            let r = evaluate(&sac, &a.env, a.eval_episodes, eval_seed)?;
            last_eval = Some(r.mean);
            m.eval.set(r.mean);
            env_steps = replay_inserted(&mut info_client, &a.table).or(env_steps);
            record_eval(
                &mut run,
                &mut tb,
                &mut curve,
                (env_steps, updates),
                &r,
                false,
                t0.elapsed().as_secs_f64(),
            )?;
            curve_png(&curve, &run, &a.env);
            if let Some(h) = &server {
                h.update_info(|i| i.last_eval_return = Some(r.mean));
                h.set_state(state::TRAINING);
            }
        }
        if last_report.elapsed() >= Duration::from_secs(2) {
            last_report = Instant::now();
            let lag = s
                .batch
                .policy_version
                .iter()
                .map(|&v| updates.saturating_sub(v) as f64)
                .sum::<f64>()
                / s.batch.len() as f64;
            let ups = (updates - resumed_at) as f64 / update_time.max(1e-9);
            env_steps = replay_inserted(&mut info_client, &a.table).or(env_steps);
            m.updates_per_s.set(ups);
            if let Some(n) = env_steps {
                m.env_steps.set(n as f64);
            }
            if let Some(h) = &server {
                h.update_info(|i| {
                    i.updates = updates;
                    i.updates_per_s = ups;
                    i.policy_lag_mean = lag;
                    i.env_steps_sampled = updates * batch as u64;
                });
            }
            let step = env_steps.unwrap_or(updates) as i64;
            for (tag, v) in [
                ("train/critic_loss", stats.critic_loss),
                ("train/actor_loss", stats.actor_loss),
                ("train/ent_coef", stats.alpha),
                ("train/entropy", stats.entropy),
                ("train/n_updates", updates as f64),
                ("train/updates_per_s", ups),
                ("train/policy_lag_mean", lag),
            ] {
                tb.scalar(tag, step, v as f32)?;
            }
            tb.flush()?;
            run.log(&serde_json::json!({
                "kind": "learner", "updates": updates, "critic_loss": stats.critic_loss,
                "actor_loss": stats.actor_loss, "alpha": stats.alpha,
                "updates_per_s": ups, "policy_lag_mean": lag, "last_eval": last_eval,
                "env_steps": env_steps, "reward_version": reward.as_ref().map(|r| r.0),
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
        publish(&sac, &mut publisher, &server, &m)?;
    }
    if let Some(h) = &server {
        h.set_state(state::EVALUATING);
    }
    let r = evaluate(&sac, &a.env, a.eval_episodes, eval_seed)?;
    env_steps = replay_inserted(&mut info_client, &a.table).or(env_steps);
    record_eval(
        &mut run,
        &mut tb,
        &mut curve,
        (env_steps, sac.updates()),
        &r,
        true,
        t0.elapsed().as_secs_f64(),
    )?;
    curve_png(&curve, &run, &a.env);
    if let Some(h) = &server {
        h.update_info(|i| {
            i.updates = sac.updates();
            i.last_eval_return = Some(r.mean);
        });
        h.set_state(state::DONE);
    }
    let summary = serde_json::json!({
        "env": a.env, "updates": sac.updates(), "seed": a.seed,
        "eval_return_mean": r.mean, "eval_return_std": r.std,
        "updates_per_s": (sac.updates() - resumed_at) as f64 / update_time.max(1e-9),
        "resumed_at": resumed_at, "env_steps": env_steps,
        "reward_version": reward.as_ref().map(|r| r.0),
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
    if a.keep_serving {
        use std::io::Write;
        std::io::stdout().flush()?;
        tracing::info!("training done; serving the policy until SIGINT/SIGTERM");
        while !crate::signals::stop_requested() {
            std::thread::sleep(Duration::from_millis(200));
        }
    }
    Ok(())
}

/// Broadcasts the policy as version = its update count, over shm and/or gRPC (a no-op when
/// neither is configured).
fn publish(
    sac: &Sac,
    shm: &mut Option<maxent_proto::weights::WeightPublisher>,
    grpc: &Option<LearnerHandle>,
    m: &Metrics,
) -> Result<()> {
    if shm.is_none() && grpc.is_none() {
        return Ok(());
    }
    let (version, bytes) = (sac.updates(), sac.policy_bytes()?);
    if let Some(p) = shm.as_mut() {
        p.publish(version, &bytes)?;
    }
    if let Some(h) = grpc {
        h.publish(version, bytes)?;
    }
    m.version.set(version as f64);
    Ok(())
}

/// Env steps so far: the replay table's inserted count.
fn replay_inserted(c: &mut ReplayClient, table: &str) -> Option<u64> {
    c.info(Duration::from_secs(1))
        .ok()?
        .tables
        .into_iter()
        .find(|t| t.name == table)
        .map(|t| t.inserted)
}

/// An evaluation into metrics.jsonl, TensorBoard and the curve.
fn record_eval(
    run: &mut RunDir,
    tb: &mut EventWriter,
    curve: &mut crate::curve::LearningCurve,
    (env_steps, updates): (Option<u64>, u64),
    r: &maxent_learner::EvalResult,
    last: bool,
    wall_s: f64,
) -> Result<()> {
    run.log(&serde_json::json!({
        "kind": "eval", "step": env_steps, "updates": updates,
        "eval_return_mean": r.mean, "eval_return_std": r.std, "final": last, "wall_s": wall_s,
        "unix_s": std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0.0, |d| d.as_secs_f64()),
    }))?;
    let step = env_steps.unwrap_or(updates);
    tb.scalar("eval/mean_reward", step as i64, r.mean as f32)?;
    tb.scalar("eval/std_reward", step as i64, r.std as f32)?;
    tb.flush()?;
    curve.push_eval(step, r.mean);
    Ok(())
}

/// Rewrites `learning_curve.png`; a plotting failure is logged, not fatal.
fn curve_png(curve: &crate::curve::LearningCurve, run: &RunDir, env: &str) {
    if let Err(e) = curve.write(&run.file("learning_curve.png"), env) {
        tracing::warn!("learning curve: {e:#}");
    }
}
