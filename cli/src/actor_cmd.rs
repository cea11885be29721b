//! `maxent actor`: steps K environments and ships every transition to the replay service,
//! buffering (bounded) and retrying while the service is away, so nothing is lost when it comes
//! back. With `--weights NAME` it acts with the newest policy the learner broadcast on
//! `NAME` (iceoryx2 publish-subscribe), picked up between steps; until the first one arrives it
//! acts uniformly at random, as SAC does before learning starts. `--explore` chooses how it
//! explores once it has a policy (see `maxent_actor::exploration` for the spec grammar): the
//! policy's own sampling (default), ε-greedy, the Ape-X per-actor ε (with `--num-actors`), or a
//! bandit meta-controller picking an exploration arm per episode.
//!
//! Weights come over shared memory (`--weights shm://NAME`, or a bare NAME) on one host, or as
//! a gRPC stream from the learner's PolicyService (`--weights http://HOST:PORT`) across hosts.
//! SIGTERM or Ctrl-C stops stepping and ships what is buffered before exiting.

use anyhow::{bail, Result};
use maxent_actor::{Collector, EpisodeStat, Exploration, ExplorationSpec, Shipper};
use maxent_core::batch::Batch;
use maxent_core::rng::Rng;
use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct ActorArgs {
    /// Replay service URL: shm://NAME or http://HOST:PORT.
    #[arg(long)]
    pub replay: String,
    /// Replay table to insert into.
    #[arg(long, default_value = "replay")]
    pub table: String,
    /// Gymnasium id of the environment.
    #[arg(long, default_value = "Pendulum-v1")]
    pub env: String,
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
    /// Stop after this many env steps (all envs together); 0 = run until killed.
    #[arg(long, default_value_t = 0)]
    pub steps: u64,
    /// Transitions per insert.
    #[arg(long, default_value_t = 64)]
    pub ship_every: usize,
    /// Transitions held while the replay service is away; when full, stepping pauses.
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
    /// apex[:eps=0.4,alpha=7] | bandit:sw-ucb | bandit:thompson[,arms=eps0|eps0.1|scale2].
    #[arg(long, default_value = "policy")]
    pub explore: ExplorationSpec,
    /// Number of actors in the fleet (Ape-X's N; --actor-id must be below it for apex).
    #[arg(long, default_value_t = 1)]
    pub num_actors: usize,
    /// Insert every transition with reward 0 instead of the env's: inverse RL, where the
    /// learner must learn from a learned reward and the true one stays out of replay (the
    /// actor's own episode returns, logged, still use it). Also set by the environment
    /// variable MAXENT_HIDE_REWARD=true (or 1; false, 0 or empty: not).
    #[arg(long)]
    pub hide_reward: bool,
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

/// An id from the host name (FNV-1a, kept below 10^6 so it stays readable in logs).
fn host_actor_id() -> u32 {
    let host = std::fs::read_to_string("/etc/hostname")
        .ok()
        .map(|h| h.trim().to_string())
        .filter(|h| !h.is_empty())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| format!("pid{}", std::process::id()));
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in host.bytes() {
        h = (h ^ b as u64).wrapping_mul(0x100_0000_01b3);
    }
    (h % 1_000_000) as u32
}

/// MAXENT_HIDE_REWARD as a boolean: unset, empty, `0` or `false` is false; `1` or `true` true.
fn hide_reward_env() -> Result<bool> {
    match std::env::var("MAXENT_HIDE_REWARD")
        .as_deref()
        .map(str::trim)
    {
        Err(_) | Ok("" | "0" | "false") => Ok(false),
        Ok("1" | "true") => Ok(true),
        Ok(other) => bail!("MAXENT_HIDE_REWARD={other:?}: expected true, false, 1 or 0"),
    }
}

pub fn run(mut a: ActorArgs) -> Result<()> {
    a.hide_reward |= hide_reward_env()?;
    if a.envs == 0 || a.ship_every == 0 {
        bail!("--envs and --ship-every must be at least 1");
    }
    let auto = a.actor_id == ActorId::Auto;
    let actor_id = match a.actor_id {
        ActorId::Fixed(i) => i,
        ActorId::Auto => host_actor_id(),
    };
    tracing::info!(actor_id, "actor");
    // The Ape-X slot: the id itself, or for an auto id, the id mod the fleet size.
    let slot = if auto {
        actor_id as usize % a.num_actors.max(1)
    } else {
        actor_id as usize
    };
    let mut rng = Rng::seed(a.seed).fork(actor_id as u64 + 1);
    // Checked before anything connects. A bandit forks its stream off a copy of `rng`, so the
    // choice of exploration leaves the env and policy draws as they were.
    let mut exploration =
        Exploration::new(&a.explore, slot, a.num_actors, a.envs, &mut rng.clone())?;
    let mut collector = Collector::new(&a.env, a.envs, actor_id, &mut rng)?;
    let mut shipper = Shipper::new(&a.replay, &a.table, a.buffer)?;
    let mut batch = Batch::with_capacity(collector.spec(), a.ship_every + a.envs);
    let mut finished: Vec<EpisodeStat> = Vec::new();
    let space = collector.action_space().clone();
    let mut weights = match &a.weights {
        Some(url) => Some(Weights::connect(url)?),
        None => None,
    };
    let mut weights_log = match &a.weights_log {
        Some(p) => Some(
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(p)?,
        ),
        None => None,
    };
    let registry = crate::metrics::Registry::with_labels(&[("actor_id", &actor_id.to_string())]);
    let m_steps = registry.counter("maxent_actor_env_steps_total", "Env steps taken.");
    let m_sps = registry.gauge(
        "maxent_actor_env_steps_per_second",
        "Env steps per second since this process started.",
    );
    let m_episodes = registry.counter("maxent_actor_episodes_total", "Episodes finished.");
    let m_return = registry.gauge(
        "maxent_actor_episode_return",
        "Return of the last finished episode.",
    );
    let m_version = registry.gauge(
        "maxent_actor_policy_version",
        "Version of the policy acting (0: random warm-up).",
    );
    let m_queued = registry.gauge(
        "maxent_actor_queued_transitions",
        "Transitions buffered, not yet acknowledged by replay.",
    );
    let m_failures = registry.counter(
        "maxent_actor_insert_failures_total",
        "Inserts that failed and were retried.",
    );
    if let Some(addr) = a.metrics_listen {
        let bound = crate::metrics::serve(addr, registry.clone())?;
        tracing::info!("metrics at http://{bound}/metrics");
    }
    crate::signals::install();
    // The policy network, shaped by the env's preset (the learner uses the same one).
    let preset = maxent_learner::preset::sac_for(&a.env).map_err(anyhow::Error::msg)?;
    let mut policy = maxent_core::sac::Sac::new(
        preset,
        &collector.observation_space(),
        &space,
        &mut rng.fork(99),
        &candle_core::Device::Cpu,
    )?;
    let mut version: Option<u64> = None;
    let t0 = Instant::now();
    let mut last_report = Instant::now();
    let mut episodes = 0u64;
    let mut failures_seen = 0;
    while a.steps == 0 || collector.env_steps < a.steps {
        if crate::signals::stop_requested() {
            tracing::info!("stopping: shipping what is buffered");
            break;
        }
        if shipper.is_full() {
            // Backpressure: hold the buffer, retry, step again once there is room.
            if let Some(e) = shipper.flush() {
                bail!("replay refuses our transitions: {e}");
            }
            std::thread::sleep(Duration::from_millis(5));
            continue;
        }
        if let Some(w) = weights.as_mut() {
            if let Some((v, bytes)) = w.latest()? {
                policy.load_policy_bytes(&bytes)?;
                version = Some(v);
                m_version.set(v as f64);
                if let Some(f) = weights_log.as_mut() {
                    writeln!(f, "{v} {}", monotonic_ns())?;
                }
            }
        }
        collector.step::<anyhow::Error>(
            |obs| match version {
                Some(_) => Ok(exploration.actions(obs, &policy, &space, &mut rng)?),
                None => Ok(exploration.warmup_actions(&space, &mut rng)),
            },
            version.unwrap_or(0),
            &mut batch,
            &mut finished,
        )?;
        if a.hide_reward {
            // This step's transitions are the batch's last `envs`.
            let n = batch.reward.len();
            batch.reward[n - a.envs..].fill(0.0);
        }
        if !finished.is_empty() {
            // This step's transitions are the batch's last `envs`, in env order.
            exploration.episodes_finished(&batch.episode_id[batch.len() - a.envs..], &finished);
        }
        m_steps.inc_by(a.envs as u64);
        for e in finished.drain(..) {
            episodes += 1;
            m_episodes.inc();
            m_return.set(e.ret);
        }
        if batch.len() >= a.ship_every {
            shipper.push(&mut batch);
        } else if let Some(e) = shipper.flush() {
            bail!("replay refuses our transitions: {e}");
        }
        if last_report.elapsed() >= Duration::from_secs(2) {
            last_report = Instant::now();
            m_sps.set(collector.env_steps as f64 / t0.elapsed().as_secs_f64().max(1e-9));
            m_queued.set(shipper.queued() as f64);
            m_failures.inc_by(shipper.stats.failures - failures_seen);
            failures_seen = shipper.stats.failures;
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
    // Ship the tail, waiting for the service as long as it takes to come back (bounded by a
    // generous limit so a gone service does not hang us forever; shorter when asked to stop).
    shipper.push(&mut batch);
    let wait = if crate::signals::stop_requested() {
        5
    } else {
        300
    };
    let deadline = Instant::now() + Duration::from_secs(wait);
    while shipper.queued() > 0 {
        if Instant::now() > deadline {
            bail!(
                "replay did not come back within {wait} s; {} transitions not shipped",
                shipper.queued()
            );
        }
        if let Some(e) = shipper.flush() {
            bail!("replay refuses our transitions: {e}");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    println!(
        "{}",
        serde_json::json!({
            "actor_id": actor_id, "env_steps": collector.env_steps, "episodes": episodes,
            "acked": shipper.stats.acked, "insert_failures": shipper.stats.failures,
            "policy_version": version, "exploration": exploration.describe(),
            "wall_s": t0.elapsed().as_secs_f64(),
        })
    );
    Ok(())
}

/// Where new policy weights come from.
pub(crate) enum Weights {
    Shm(Box<maxent_proto::weights::WeightSubscriber>),
    Grpc(maxent_proto::weights_grpc::GrpcWeightSubscriber),
}

impl Weights {
    pub(crate) fn connect(url: &str) -> Result<Self> {
        if url.starts_with("http://") || url.starts_with("https://") {
            return Ok(Self::Grpc(
                maxent_proto::weights_grpc::GrpcWeightSubscriber::connect(url)?,
            ));
        }
        let name = url.strip_prefix("shm://").unwrap_or(url);
        Ok(Self::Shm(Box::new(
            maxent_proto::weights::WeightSubscriber::connect(name)?,
        )))
    }

    /// Newer weights than those last returned, if any (never blocks).
    pub(crate) fn latest(&mut self) -> Result<Option<(u64, Vec<u8>)>> {
        Ok(match self {
            Self::Shm(w) => w.latest()?,
            Self::Grpc(w) => w.latest()?,
        })
    }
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
    use clap::Parser;
    use maxent_core::sac::Sac;
    use maxent_core::space::Space;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        actor: ActorArgs,
    }

    fn parse(args: &[&str]) -> Result<ActorArgs, clap::Error> {
        Cli::try_parse_from(["actor", "--replay", "shm://r"].iter().chain(args)).map(|c| c.actor)
    }

    #[test]
    fn explore_flags_parse_with_defaults_and_clear_errors() {
        let a = parse(&[]).unwrap();
        assert_eq!(a.explore, ExplorationSpec::Policy);
        assert_eq!(a.num_actors, 1);
        let a = parse(&["--explore", "apex", "--num-actors", "8", "--actor-id", "7"]).unwrap();
        assert_eq!(a.explore, "apex:eps=0.4,alpha=7".parse().unwrap());
        assert_eq!(a.num_actors, 8);
        let e = parse(&["--explore", "eps:2"]).err().unwrap().to_string();
        assert!(
            e.contains("--explore") && e.contains("not a probability"),
            "{e}"
        );
    }

    /// A Pendulum policy shaped by its preset, as the actor builds it.
    fn pendulum_policy() -> (Sac, Space) {
        let mut rng = Rng::seed(0);
        let c = Collector::new("Pendulum-v1", 1, 0, &mut rng).unwrap();
        let sac = Sac::new(
            maxent_learner::preset::sac_for("Pendulum-v1").unwrap(),
            &c.observation_space(),
            c.action_space(),
            &mut rng,
            &candle_core::Device::Cpu,
        )
        .unwrap();
        (sac, c.action_space().clone())
    }

    /// With the real SAC policy: the default and ε = 0 are the policy's own samples, ε = 1 only
    /// random actions in bounds, and a noise-scale-0 arm the deterministic action.
    #[test]
    fn exploration_with_the_sac_policy() {
        let (sac, space) = pendulum_policy();
        let k = 4;
        let obs = Rng::seed(1).normal_vec_f32(k * 3);
        for text in ["policy", "eps:0"] {
            let mut ex =
                Exploration::new(&text.parse().unwrap(), 0, 1, k, &mut Rng::seed(0)).unwrap();
            let a = ex.actions(&obs, &sac, &space, &mut Rng::seed(2)).unwrap();
            assert_eq!(
                a,
                sac.act(&obs, false, &mut Rng::seed(2)).unwrap(),
                "{text}"
            );
        }
        let mut ex =
            Exploration::new(&"eps:1".parse().unwrap(), 0, 1, k, &mut Rng::seed(0)).unwrap();
        let mut rng = Rng::seed(3);
        for _ in 0..200 {
            let a = ex.actions(&obs, &sac, &space, &mut rng).unwrap();
            assert!(a.chunks(1).all(|x| space.contains(x)), "{a:?}");
        }
        let spec = "bandit:sw-ucb,arms=scale0".parse().unwrap();
        let mut ex = Exploration::new(&spec, 0, 1, k, &mut Rng::seed(0)).unwrap();
        let a = ex.actions(&obs, &sac, &space, &mut Rng::seed(4)).unwrap();
        assert_eq!(a, sac.act(&obs, true, &mut Rng::seed(0)).unwrap());
    }
}
