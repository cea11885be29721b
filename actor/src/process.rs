//! The actor process (`maxent actor`): steps K environments and ships every transition to the
//! replay service; while the service is away it stops stepping, holds what it had not yet
//! delivered and retries with backoff, so nothing is lost when it comes back (and no burst of
//! stale-policy transitions follows). With `weights` it acts with the newest policy the learner
//! broadcast (shm or gRPC, picked up between steps); until the first one arrives it acts
//! uniformly at random, as SAC does before learning starts. `explore` chooses how it explores
//! once it has a policy (see [`crate::exploration`] for the spec grammar).
//!
//! [`ActorConfig`] holds every knob with its default (it is also the `maxent actor` flags);
//! [`run`] is the process. A stop request ends stepping and ships what is buffered.

use crate::collector::{Collector, EpisodeStat};
use crate::exploration::{Exploration, ExplorationError, ExplorationSpec};
use crate::shipper::Shipper;
use maxent_core::batch::Batch;
use maxent_core::rng::Rng;
use maxent_core::sac::{Sac, SacError};
use maxent_proto::metrics::Metrics;
use maxent_proto::stop::Stop;
use maxent_proto::weights::{WeightSource, WeightSourceError};
use serde::Serialize;
use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// How long a finished (or stopped) actor waits for replay to take what it still holds.
pub const DRAIN_WAIT: Duration = Duration::from_secs(300);
/// The same when asked to stop: the supervisor's grace period is short.
pub const DRAIN_WAIT_STOPPING: Duration = Duration::from_secs(5);

/// Every knob of the actor, with its default.
#[derive(clap::Args, Clone, Debug)]
pub struct ActorConfig {
    /// Replay service URL: shm://NAME or http://HOST:PORT.
    #[arg(long)]
    pub replay: String,
    /// Replay table to insert into.
    #[arg(long, default_value = "replay")]
    pub table: String,
    /// The environment: a built-in id (Pendulum-v1, MountainCarContinuous-v0, CartPole-v1),
    /// gym:ID for any Gymnasium id (a Python env host this actor starts and supervises; see
    /// --python), or grpc://HOST:PORT/ID for an env host that runs elsewhere.
    #[arg(long, default_value = "Pendulum-v1")]
    pub env: String,
    /// Seconds to keep reconnecting to a remote env that went away (its episodes in flight are
    /// dropped, new ones start) before the actor fails.
    #[arg(long, default_value_t = 60.0)]
    pub env_reconnect_s: f64,
    /// Environments stepped together.
    #[arg(long, default_value_t = 1)]
    pub envs: usize,
    /// This actor's id (tags its transitions; seeds its streams with --seed). `auto`: derived
    /// from the host name (for replicas that are started alike, e.g. `docker compose --scale`);
    /// with `--explore apex` an auto id takes the Ape-X slot id mod --num-actors.
    #[arg(long, default_value = "0", value_parser = parse_actor_id)]
    pub actor_id: ActorId,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Which start of this actor this is (0: the first). A restart with the next number draws
    /// new env and action streams and numbers its episodes from N·2^32, so it does not step
    /// its predecessor's episodes again; `maxent up` passes its restart count. `auto` takes N
    /// from the clock (milliseconds, in 1..2^32), for a supervisor that restarts with the
    /// same arguments (compose, Kubernetes): every start differs, a first one included.
    #[arg(long, default_value = "0", value_parser = parse_incarnation)]
    pub incarnation: u64,
    /// Stop after this many env steps (all envs together); 0 = run until stopped.
    #[arg(long, default_value_t = 0)]
    pub steps: u64,
    /// Transitions per insert.
    #[arg(long, default_value_t = 64)]
    pub ship_every: usize,
    /// The producer id this actor's batches are tagged with, for exactly-once inserts (each
    /// batch is stored once however often a lost ack makes the actor resend it): stable across
    /// restarts, unique in the fleet. Default HOST/actor-ID; `none` sends untagged batches
    /// (delivery at least once). Each start is a new epoch, which fences an older incarnation.
    #[arg(long, default_value = "")]
    pub producer_id: String,
    /// The most transitions held unacknowledged; when full, stepping pauses. (Stepping also
    /// pauses whenever replay is away, so this bounds only what was in flight.)
    #[arg(long, default_value_t = 100_000)]
    pub buffer: usize,
    /// Policy weights: shm://NAME (or NAME) the learner publishes on, or http://HOST:PORT of
    /// the learner's gRPC server; none = random actions.
    #[arg(long)]
    pub weights: Option<String>,
    /// Prometheus metrics endpoint (env steps, episodes, policy version, queue, failures).
    #[arg(long)]
    pub metrics_listen: Option<SocketAddr>,
    /// Append "VERSION MONOTONIC_NS" to this file each time new weights are applied (for
    /// `maxent bench cluster`'s broadcast latency).
    #[arg(long, hide = true)]
    pub weights_log: Option<PathBuf>,
    /// Exploration once weights arrived: policy | eps:0.1 | eps:start=1,end=0.05,steps=20000 |
    /// apex[:eps=0.4,alpha=7] | bandit:sw-ucb | bandit:thompson[,arms=eps0|eps0.1|scale2] |
    /// pink[:scale=1,len=1024] | colored:beta=2 (temporally correlated noise in the policy's
    /// Gaussian sample, 1/f^β; box actions only).
    #[arg(long, default_value = "policy")]
    pub explore: ExplorationSpec,
    /// Number of actors in the fleet (Ape-X's N; --actor-id must be below it for apex).
    #[arg(long, default_value_t = 1)]
    pub num_actors: usize,
    /// Insert every transition with reward 0 instead of the env's: inverse RL, where the
    /// learner must learn from a learned reward and the true one stays out of replay (the
    /// actor's own episode returns, logged, still use it). Takes true/false, 1/0, yes/no.
    #[arg(
        long,
        env = "MAXENT_HIDE_REWARD",
        value_parser = parse_bool,
        num_args = 0..=1,
        default_value = "false",
        default_missing_value = "true"
    )]
    pub hide_reward: bool,
}

/// A boolean flag's value, also from its environment variable: true/1/yes/on or
/// false/0/no/off; empty is false (compose passes unset variables as empty).
fn parse_bool(s: &str) -> Result<bool, String> {
    match s.trim().to_ascii_lowercase().as_str() {
        "1" | "true" | "yes" | "on" => Ok(true),
        "" | "0" | "false" | "no" | "off" => Ok(false),
        other => Err(format!(
            "{other:?}: expected true or false (1/0, yes/no, on/off)"
        )),
    }
}

/// `--actor-id`: a number, or `auto`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ActorId {
    Fixed(u32),
    Auto,
}

fn parse_actor_id(s: &str) -> Result<ActorId, String> {
    if s == "auto" {
        return Ok(ActorId::Auto);
    }
    s.parse()
        .map(ActorId::Fixed)
        .map_err(|_| format!("{s:?} is neither a non-negative integer nor `auto`"))
}

fn parse_incarnation(s: &str) -> Result<u64, String> {
    if s == "auto" {
        let ms = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_err(|e| format!("the clock is before 1970: {e}"))?
            .as_millis() as u64;
        return Ok(clock_incarnation(ms));
    }
    match s.parse::<u64>() {
        Ok(n) if n < 1 << 32 => Ok(n),
        _ => Err(format!("{s:?} is neither an integer in 0..2^32 nor `auto`")),
    }
}

/// The incarnation of `--incarnation auto` at `ms` milliseconds since 1970: in 1..2^32 (its
/// episodes, from N·2^32, stay in u64), distinct for starts less than ~49 days apart.
fn clock_incarnation(ms: u64) -> u64 {
    ms % ((1 << 32) - 1) + 1
}

fn host_name() -> String {
    std::fs::read_to_string("/etc/hostname")
        .ok()
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| format!("pid{}", std::process::id()))
}

/// An id from the host name (FNV-1a, kept below 10^6 so it stays readable in logs).
fn host_actor_id() -> u32 {
    let host = host_name();
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in host.bytes() {
        h = (h ^ b as u64).wrapping_mul(0x100_0000_01b3);
    }
    (h % 1_000_000) as u32
}

/// What a finished actor reports (its last line on stdout).
#[derive(Clone, Debug, Serialize)]
pub struct ActorSummary {
    pub actor_id: u32,
    pub env_steps: u64,
    pub episodes: u64,
    pub acked: u64,
    pub insert_failures: u64,
    /// Resends replay recognised as stored already (exactly-once inserts).
    pub duplicates: u64,
    /// The producer id and epoch the batches were tagged with (none: untagged).
    pub producer: Option<String>,
    pub epoch: Option<u64>,
    pub policy_version: Option<u64>,
    /// Times a remote env was brought back after its host went away.
    pub env_reconnects: u64,
    /// Episodes dropped because their env went away.
    pub episodes_abandoned: u64,
    pub exploration: serde_json::Value,
    pub wall_s: f64,
}

/// Why the actor stopped early.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    #[error("--envs and --ship-every must be at least 1")]
    ZeroKnob,
    #[error(transparent)]
    Exploration(#[from] ExplorationError),
    #[error(transparent)]
    Env(#[from] maxent_core::env::EnvError),
    #[error(transparent)]
    Replay(#[from] maxent_proto::client::ClientError),
    #[error("replay refuses our transitions: {0}")]
    Refused(String),
    #[error("replay did not come back within {secs} s; {queued} transitions not shipped")]
    Undelivered { secs: u64, queued: usize },
    #[error("weights: {0}")]
    Weights(#[from] WeightSourceError),
    #[error("policy: {0}")]
    Policy(#[from] SacError),
    #[error(transparent)]
    Io(#[from] std::io::Error),
}

/// Runs the actor until `cfg.steps` env steps (0: until `stop`), then ships what it holds.
pub fn run(cfg: &ActorConfig, stop: &Stop) -> Result<ActorSummary, ActorError> {
    if cfg.envs == 0 || cfg.ship_every == 0 {
        return Err(ActorError::ZeroKnob);
    }
    let auto = cfg.actor_id == ActorId::Auto;
    let actor_id = match cfg.actor_id {
        ActorId::Fixed(i) => i,
        ActorId::Auto => host_actor_id(),
    };
    tracing::info!(actor_id, "actor");
    // The Ape-X slot: the id itself, or for an auto id, the id mod the fleet size.
    let slot = if auto {
        actor_id as usize % cfg.num_actors.max(1)
    } else {
        actor_id as usize
    };
    let mut rng = Rng::seed(cfg.seed).fork(actor_id as u64 + 1);
    if cfg.incarnation > 0 {
        // Incarnation 0 keeps the streams a first start always had.
        rng = rng.fork(u64::MAX - cfg.incarnation);
    }
    // Checked before anything connects. A bandit forks its stream off a copy of `rng`, so the
    // choice of exploration leaves the env and policy draws as they were.
    let mut exploration = Exploration::new(
        &cfg.explore,
        slot,
        cfg.num_actors,
        cfg.envs,
        &mut rng.clone(),
    )?;
    let env = maxent_proto::envs::open_default(&cfg.env, cfg.envs)?;
    let mut collector = Collector::new(env, actor_id, &mut rng)?
        .first_episode(cfg.incarnation << 32)
        .reconnect_for(Duration::from_secs_f64(cfg.env_reconnect_s.max(0.0)));
    let mut shipper = Shipper::new(&cfg.replay, &cfg.table, cfg.buffer)?;
    match cfg.producer_id.as_str() {
        "none" => {}
        "" => shipper = shipper.with_producer(format!("{}/actor-{actor_id}", host_name())),
        id => shipper = shipper.with_producer(id),
    }
    if let Some((id, epoch)) = shipper.producer() {
        tracing::info!(producer = id, epoch, "tagging inserts (exactly once)");
    }
    let mut batch = Batch::with_capacity(collector.spec(), cfg.ship_every + cfg.envs);
    let mut finished: Vec<EpisodeStat> = Vec::new();
    let space = collector.action_space().clone();
    crate::exploration::check_space(&cfg.explore, &space)?;
    let mut weights = match &cfg.weights {
        Some(url) => Some(WeightSource::connect(url)?),
        None => None,
    };
    let mut weights_log = match &cfg.weights_log {
        Some(p) => Some(
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(p)?,
        ),
        None => None,
    };
    let metrics = Metrics::with_labels(&[("actor_id", &actor_id.to_string())]);
    let m_steps = metrics.counter("maxent_actor_env_steps_total", "Env steps taken.");
    let m_sps = metrics.gauge(
        "maxent_actor_env_steps_per_second",
        "Env steps per second since this process started.",
    );
    let m_episodes = metrics.counter("maxent_actor_episodes_total", "Episodes finished.");
    let m_return = metrics.gauge(
        "maxent_actor_episode_return",
        "Return of the last finished episode.",
    );
    let m_version = metrics.gauge(
        "maxent_actor_policy_version",
        "Version of the policy acting (0: random warm-up).",
    );
    let m_queued = metrics.gauge(
        "maxent_actor_queued_transitions",
        "Transitions buffered, not yet acknowledged by replay.",
    );
    let m_failures = metrics.counter(
        "maxent_actor_insert_failures_total",
        "Inserts that failed and were retried.",
    );
    let m_acked = metrics.counter(
        "maxent_actor_acked_transitions_total",
        "Transitions replay acknowledged (durable), this incarnation.",
    );
    let m_duplicates = metrics.counter(
        "maxent_actor_duplicate_acks_total",
        "Resent batches replay recognised as stored already (exactly-once inserts).",
    );
    if let Some(addr) = cfg.metrics_listen {
        let bound = metrics.serve(addr)?;
        tracing::info!("metrics at http://{bound}/metrics");
    }
    // The policy is built from the first weights that arrive (their metadata gives its shape).
    let mut policy: Option<Sac> = None;
    let mut version: Option<u64> = None;
    let t0 = Instant::now();
    let mut last_report = Instant::now();
    let mut episodes = 0u64;
    let mut failures_seen = 0;
    let (mut acked_seen, mut duplicates_seen) = (0, 0);
    while cfg.steps == 0 || collector.env_steps < cfg.steps {
        if stop.requested() {
            tracing::info!("stopping: shipping what is buffered");
            break;
        }
        if shipper.is_full() || shipper.is_away() {
            // Backpressure: while replay is away (or the buffer is full) hold what is buffered,
            // retry, and step again once it acknowledges. Stepping on would fill the buffer at
            // the env's full speed with one stale policy's actions — thousands of transitions a
            // second that then crowd out fresh data (replay's rate limiter paces actors only
            // while it answers).
            if let Some(e) = shipper.flush() {
                return Err(ActorError::Refused(e.to_string()));
            }
            std::thread::sleep(Duration::from_millis(5));
            continue;
        }
        if let Some(w) = weights.as_mut() {
            if let Some((v, bytes)) = w.latest()? {
                match policy.as_mut() {
                    Some(p) => p.load_policy_bytes(&bytes)?,
                    None => {
                        policy = Some(Sac::from_policy_bytes(&bytes, &candle_core::Device::Cpu)?)
                    }
                }
                version = Some(v);
                m_version.set(v as f64);
                if let Some(f) = weights_log.as_mut() {
                    writeln!(f, "{v} {}", monotonic_ns())?;
                }
            }
        }
        let stored = collector.step::<ActorError>(
            |obs| match &policy {
                Some(p) => Ok(exploration.actions(obs, p, &space, &mut rng)?),
                None => Ok(exploration.warmup_actions(&space, &mut rng)),
            },
            version.unwrap_or(0),
            &mut batch,
            &mut finished,
        )?;
        if cfg.hide_reward {
            // This step's transitions are the batch's last `stored`.
            let n = batch.reward.len();
            batch.reward[n - stored..].fill(0.0);
        }
        if !finished.is_empty() {
            // This step's transitions are the batch's last `envs`, in env order.
            exploration.episodes_finished(&batch.episode_id[batch.len() - cfg.envs..], &finished);
        }
        m_steps.inc_by(stored as u64);
        for e in finished.drain(..) {
            episodes += 1;
            m_episodes.inc();
            m_return.set(e.ret);
        }
        if batch.len() >= cfg.ship_every {
            shipper.push(&mut batch);
        } else if let Some(e) = shipper.flush() {
            return Err(ActorError::Refused(e.to_string()));
        }
        if shipper.stats.acked != acked_seen {
            m_acked.inc_by(shipper.stats.acked - acked_seen);
            acked_seen = shipper.stats.acked;
        }
        if last_report.elapsed() >= Duration::from_secs(2) {
            last_report = Instant::now();
            m_sps.set(collector.env_steps as f64 / t0.elapsed().as_secs_f64().max(1e-9));
            m_queued.set(shipper.queued() as f64);
            m_failures.inc_by(shipper.stats.failures - failures_seen);
            failures_seen = shipper.stats.failures;
            m_duplicates.inc_by(shipper.stats.duplicates - duplicates_seen);
            duplicates_seen = shipper.stats.duplicates;
            tracing::info!(
                env_steps = collector.env_steps,
                episodes,
                acked = shipper.stats.acked,
                queued = shipper.queued(),
                failures = shipper.stats.failures,
                explore = %exploration.summary(),
                "actor {}",
                actor_id
            );
        }
    }
    // Ship the tail, waiting for the service as long as it takes to come back (bounded, so a
    // gone service does not hang us forever; shorter when asked to stop).
    shipper.push(&mut batch);
    let wait = if stop.requested() {
        DRAIN_WAIT_STOPPING
    } else {
        DRAIN_WAIT
    };
    let deadline = Instant::now() + wait;
    while shipper.queued() > 0 {
        if Instant::now() > deadline {
            return Err(ActorError::Undelivered {
                secs: wait.as_secs(),
                queued: shipper.queued(),
            });
        }
        if let Some(e) = shipper.flush() {
            return Err(ActorError::Refused(e.to_string()));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(ActorSummary {
        actor_id,
        env_steps: collector.env_steps,
        episodes,
        acked: shipper.stats.acked,
        insert_failures: shipper.stats.failures,
        duplicates: shipper.stats.duplicates,
        producer: shipper.producer().map(|(id, _)| id.to_string()),
        epoch: shipper.producer().map(|(_, e)| e),
        policy_version: version,
        env_reconnects: collector.reconnects,
        episodes_abandoned: collector.abandoned,
        exploration: exploration.describe(),
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

/// CLOCK_MONOTONIC in nanoseconds: one clock for every process on the host.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes the struct we pass and nothing else.
    unsafe {
        libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts);
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn incarnations_parse_and_auto_ones_differ_by_start() {
        assert_eq!(parse_incarnation("0"), Ok(0));
        assert_eq!(parse_incarnation("7"), Ok(7));
        assert!(
            parse_incarnation("4294967296").is_err(),
            "2^32 would overflow its episodes"
        );
        assert!(parse_incarnation("-1").is_err());
        assert!(parse_incarnation("soon").is_err());
        let a = parse_incarnation("auto").unwrap();
        assert!((1..1 << 32).contains(&a));
        std::thread::sleep(std::time::Duration::from_millis(3));
        let b = parse_incarnation("auto").unwrap();
        assert_ne!(a, b, "two starts a few ms apart get other numbers");
        // Never 0 (the seeded first start), never 2^32 or more, and distinct across the range.
        assert_eq!(clock_incarnation(0), 1);
        assert_eq!(clock_incarnation((1 << 32) - 2), (1 << 32) - 1);
        assert_eq!(clock_incarnation((1 << 32) - 1), 1);
        let day = 86_400_000u64;
        let t = 1_797_000_000_000u64;
        assert_ne!(clock_incarnation(t), clock_incarnation(t + 40 * day));
    }
}
