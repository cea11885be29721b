//! `maxent actor`: steps K environments and ships every transition to the replay service,
//! buffering (bounded) and retrying while the service is away, so nothing is lost when it comes
//! back. With `--weights NAME` it acts with the newest policy the learner broadcast on
//! `NAME` (iceoryx2 publish-subscribe), picked up between steps; until the first one arrives it
//! acts uniformly at random, as SAC does before learning starts.

use anyhow::{bail, Result};
use maxent_actor::{Collector, EpisodeStat, Shipper};
use maxent_core::batch::Batch;
use maxent_core::rng::Rng;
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
    /// This actor's id (tags its transitions; seeds its streams with --seed).
    #[arg(long, default_value_t = 0)]
    pub actor_id: u32,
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
    /// Policy weights endpoint (shm name the learner publishes on); none = random actions.
    #[arg(long)]
    pub weights: Option<String>,
}

pub fn run(a: ActorArgs) -> Result<()> {
    if a.envs == 0 || a.ship_every == 0 {
        bail!("--envs and --ship-every must be at least 1");
    }
    let mut rng = Rng::seed(a.seed).fork(a.actor_id as u64 + 1);
    let mut collector = Collector::new(&a.env, a.envs, a.actor_id, &mut rng)?;
    let mut shipper = Shipper::new(&a.replay, &a.table, a.buffer)?;
    let mut batch = Batch::with_capacity(collector.spec(), a.ship_every + a.envs);
    let mut finished: Vec<EpisodeStat> = Vec::new();
    let space = collector.action_space().clone();
    let obs_dim = collector.spec().obs_dim;
    let mut weights = match &a.weights {
        Some(name) => Some(maxent_proto::weights::WeightSubscriber::connect(name)?),
        None => None,
    };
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
    while a.steps == 0 || collector.env_steps < a.steps {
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
            }
        }
        collector.step::<anyhow::Error>(
            |obs| match version {
                Some(_) => Ok(policy.act(obs, false, &mut rng)?),
                None => {
                    let n = obs.len() / obs_dim;
                    Ok((0..n)
                        .flat_map(|_| maxent_actor::random_action(&space, &mut rng))
                        .collect())
                }
            },
            version.unwrap_or(0),
            &mut batch,
            &mut finished,
        )?;
        episodes += finished.drain(..).count() as u64;
        if batch.len() >= a.ship_every {
            shipper.push(&mut batch);
        } else if let Some(e) = shipper.flush() {
            bail!("replay refuses our transitions: {e}");
        }
        if last_report.elapsed() >= Duration::from_secs(2) {
            last_report = Instant::now();
            tracing::info!(
                env_steps = collector.env_steps,
                episodes,
                acked = shipper.stats.acked,
                queued = shipper.queued(),
                failures = shipper.stats.failures,
                "actor {}",
                a.actor_id
            );
        }
    }
    // Ship the tail, waiting for the service as long as it takes to come back (bounded by a
    // generous limit so a gone service does not hang us forever).
    shipper.push(&mut batch);
    let deadline = Instant::now() + Duration::from_secs(300);
    while shipper.queued() > 0 {
        if Instant::now() > deadline {
            bail!(
                "replay did not come back within 300 s; {} transitions not shipped",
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
            "actor_id": a.actor_id, "env_steps": collector.env_steps, "episodes": episodes,
            "acked": shipper.stats.acked, "insert_failures": shipper.stats.failures,
            "policy_version": version,
            "wall_s": t0.elapsed().as_secs_f64(),
        })
    );
    Ok(())
}
