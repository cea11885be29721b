//! The replay service as a process (`maxent replay`): gRPC, shared memory, metrics, periodic
//! snapshots, on a tokio runtime of its own, until a stop request; then a last snapshot.
//!
//! [`ReplayProcessConfig`] holds every knob with its default (it is also the `maxent replay`
//! flags); [`run`] is the process, [`table_config`] the tables it serves.
//!
//! Security of the gRPC port: `--auth-token-file` (else `MAXENT_AUTH_TOKEN`) makes every RPC
//! but `Info` (and health/reflection) require `authorization: Bearer <token>`; `--tls-cert` with
//! `--tls-key` serve TLS only. The shm transport is same-host and not authenticated.

use crate::config::{ReplayConfig, TableConfig};
use crate::server::{self, ServerOptions};
use crate::service::Replay;
use maxent_proto::serving::{Security, SecurityError};
use maxent_proto::stop::Stop;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

/// Every knob of the replay process, with its default.
#[derive(clap::Args, Clone, Debug)]
pub struct ReplayProcessConfig {
    /// gRPC address to serve on (loopback by default).
    #[arg(long, default_value = "127.0.0.1:50051")]
    pub listen: SocketAddr,
    /// Also serve shm://NAME (iceoryx2 shared memory) for processes on this host.
    #[arg(long)]
    pub shm: Option<String>,
    /// Also serve gRPC on this Unix domain socket: clients on this host that speak gRPC (the
    /// Python ReplayWriter, gym_actor.py) connect to `unix:PATH` and skip loopback TCP.
    /// Plaintext, guarded by the file's permissions (owner and group); the token, if any, is
    /// still required. A stale socket file is replaced; the file is removed at exit.
    #[arg(long)]
    pub uds: Option<PathBuf>,
    /// Where the write-ahead log and snapshots live; restored from on start.
    #[arg(long)]
    pub data_dir: PathBuf,
    /// TOML file with the tables (see replay/src/config.rs); else one table from the flags below.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Size the default table for this environment's transitions (a built-in id, gym:ID or
    /// grpc://HOST:PORT/ID; a remote one is opened once to read its spaces).
    #[arg(long, default_value = "Pendulum-v1", conflicts_with = "config")]
    pub env: String,
    /// The default table's observation dimension, instead of reading --env's spaces.
    #[arg(long, requires = "act_dim", conflicts_with = "config")]
    pub obs_dim: Option<usize>,
    /// The default table's action dimension (a discrete action is 1), with --obs-dim.
    #[arg(long, requires = "obs_dim", conflicts_with = "config")]
    pub act_dim: Option<usize>,
    /// Name of the default table.
    #[arg(long, default_value = "replay", conflicts_with = "config")]
    pub table: String,
    /// Capacity of the default table (FIFO eviction).
    #[arg(long, default_value_t = 1_000_000, conflicts_with = "config")]
    pub capacity: usize,
    /// Transitions the default table must hold before sampling.
    #[arg(long, default_value_t = 1, conflicts_with = "config")]
    pub min_size: usize,
    /// Samples per insert the default table's limiter holds (unset: only --min-size).
    #[arg(long, conflicts_with = "config")]
    pub samples_per_insert: Option<f64>,
    /// Slack of the samples-per-insert ratio, in samples (default: 10 × --samples-per-insert).
    #[arg(long, conflicts_with = "config")]
    pub error_buffer: Option<f64>,
    /// Prometheus metrics endpoint.
    #[arg(long)]
    pub metrics_listen: Option<SocketAddr>,
    /// Seconds between background snapshots (0: only on request and at shutdown).
    #[arg(long, default_value_t = 60)]
    pub snapshot_every: u64,
    /// File holding a bearer token that every gRPC call but Info must carry
    /// (`authorization: Bearer <token>`). Unset: the token of `maxent --auth-token` (the
    /// environment variable MAXENT_AUTH_TOKEN), if any.
    #[arg(long)]
    pub auth_token_file: Option<PathBuf>,
    /// PEM certificate chain: serve gRPC over TLS (needs --tls-key).
    #[arg(long, requires = "tls_key", env = "MAXENT_TLS_CERT")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, requires = "tls_cert", env = "MAXENT_TLS_KEY")]
    pub tls_key: Option<PathBuf>,
    /// Serve beyond loopback without a token (refused otherwise): only on a network that
    /// something else guards.
    #[arg(long)]
    pub insecure: bool,
    /// Free space (MiB) the data dir's file system must keep: below it inserts get
    /// RESOURCE_EXHAUSTED while sampling goes on, and they resume once space is freed (so a full
    /// disk never cuts the log mid-write). 0 = no reserve. Default: the config's
    /// `min_free_bytes`, else 256.
    #[arg(long, env = "MAXENT_MIN_FREE_MB")]
    pub min_free_mb: Option<u64>,
    /// Do not serve: restore --data-dir as the service would (with the same table flags or
    /// --config), print one JSON line of what it holds — per table the transitions (also per
    /// actor id), identical rows held more than once, the producers' last epoch and batch
    /// number — and the log and
    /// snapshot files, then exit. Run it on a stopped service's dir (it may start a log segment).
    #[arg(long)]
    pub inspect: bool,
}

/// Why the replay process could not run.
#[derive(Debug, thiserror::Error)]
pub enum ReplayProcessError {
    #[error("{path}: {source}")]
    ConfigFile {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("replay config: {0}")]
    Config(String),
    #[error(transparent)]
    Env(#[from] maxent_core::env::EnvError),
    #[error(transparent)]
    Security(#[from] SecurityError),
    #[error("opening {dir}: {reason}")]
    Open { dir: PathBuf, reason: String },
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error("replay service: {0}")]
    Serve(String),
}

/// The tables the flags (or `--config`) describe.
pub fn table_config(a: &ReplayProcessConfig) -> Result<ReplayConfig, ReplayProcessError> {
    if let Some(path) = &a.config {
        let text =
            std::fs::read_to_string(path).map_err(|source| ReplayProcessError::ConfigFile {
                path: path.clone(),
                source,
            })?;
        return ReplayConfig::parse(&text)
            .map_err(|e| ReplayProcessError::Config(format!("{}: {e}", path.display())));
    }
    let (obs_dim, act_dim) = match (a.obs_dim, a.act_dim) {
        (Some(o), Some(d)) => (o, d),
        _ => {
            let env = maxent_proto::envs::open_default(&a.env, 1)?;
            (
                env.observation_space().flat_dim(),
                env.action_space().flat_dim(),
            )
        }
    };
    let mut t = TableConfig::new(&a.table, obs_dim, act_dim);
    t.capacity = a.capacity;
    t.min_size_to_sample = a.min_size;
    t.samples_per_insert = a.samples_per_insert;
    if let Some(spi) = a.samples_per_insert {
        t.error_buffer = a.error_buffer.unwrap_or(10.0 * spi);
    }
    let c = ReplayConfig::single(t);
    c.validate().map_err(|e| ReplayProcessError::Config(e.0))?;
    Ok(c)
}

/// `--inspect`: what `a.data_dir` holds, as JSON (see the flag's help).
pub fn inspect(a: &ReplayProcessConfig) -> Result<serde_json::Value, ReplayProcessError> {
    use std::hash::{Hash, Hasher};
    let cfg = table_config(a)?;
    let open_err = |e: crate::error::ReplayError| ReplayProcessError::Open {
        dir: a.data_dir.clone(),
        reason: e.to_string(),
    };
    let (replay, report) = Replay::open(cfg, &a.data_dir).map_err(open_err)?;
    let mut tables = Vec::new();
    for info in replay.info() {
        let held = replay.contents(&info.name).map_err(open_err)?;
        let mut seen = std::collections::HashSet::with_capacity(held.len());
        let mut repeated = 0u64;
        let mut examples = Vec::new();
        let mut by_actor = std::collections::BTreeMap::<u32, u64>::new();
        for i in 0..held.len() {
            let t = held.get(i);
            *by_actor.entry(t.actor_id).or_default() += 1;
            let mut h = std::collections::hash_map::DefaultHasher::new();
            for x in t.obs.iter().chain(&t.action).chain(&t.next_obs) {
                x.to_bits().hash(&mut h);
            }
            (t.reward.to_bits(), t.terminated, t.truncated).hash(&mut h);
            (t.actor_id, t.episode_id, t.policy_version).hash(&mut h);
            if !seen.insert(h.finish()) {
                repeated += 1;
                if examples.len() < 10 {
                    examples.push(serde_json::json!({
                        "actor_id": t.actor_id, "episode_id": t.episode_id,
                        "policy_version": t.policy_version, "obs": t.obs, "action": t.action,
                    }));
                }
            }
        }
        tables.push(serde_json::json!({
            "name": info.name, "size": info.size, "inserted": info.inserted,
            "sampled": info.sampled, "repeated_rows": repeated, "repeated_examples": examples,
            "by_actor": by_actor.iter().map(|(a, n)| (a.to_string(), serde_json::json!(n)))
                .collect::<serde_json::Map<_, _>>(),
            "producers": replay.producers_json(&info.name).map_err(open_err)?,
        }));
    }
    let files = |sub: &str| -> (usize, u64) {
        std::fs::read_dir(a.data_dir.join(sub))
            .map(|d| {
                d.flatten()
                    .filter_map(|e| e.metadata().ok())
                    .filter(|m| m.is_file())
                    .fold((0, 0), |(n, b), m| (n + 1, b + m.len()))
            })
            .unwrap_or((0, 0))
    };
    let (wal_files, wal_bytes) = files("wal");
    let (snapshot_files, snapshot_bytes) = files("snapshots");
    Ok(serde_json::json!({
        "data_dir": a.data_dir, "tables": tables,
        "restored_from_snapshot": report.snapshot, "wal_records_applied": report.wal_records_applied,
        "wal_tail": report.wal_tail, "wal_files": wal_files, "wal_bytes": wal_bytes,
        "snapshot_files": snapshot_files, "snapshot_bytes": snapshot_bytes,
    }))
}

/// Restores the service from `a.data_dir` and serves it until `stop` is requested; then a
/// final snapshot.
pub fn run(a: &ReplayProcessConfig, stop: &Stop) -> Result<(), ReplayProcessError> {
    let mut cfg = table_config(a)?;
    if let Some(mb) = a.min_free_mb {
        cfg.min_free_bytes = mb << 20;
    }
    let security = Security {
        insecure: a.insecure,
        ..Security::from_flags(
            a.auth_token_file.as_deref(),
            a.tls_cert.as_deref(),
            a.tls_key.as_deref(),
        )?
    };
    if security.requires_token() && a.shm.is_some() {
        tracing::info!("the auth token guards gRPC only; shm:// is same-host and unauthenticated");
    }
    let (replay, report) =
        Replay::open(cfg, &a.data_dir).map_err(|e| ReplayProcessError::Open {
            dir: a.data_dir.clone(),
            reason: e.to_string(),
        })?;
    for (name, size, inserted) in &report.tables {
        tracing::info!(table = %name, size, inserted, "restored");
    }
    if let Some(t) = &report.wal_tail {
        tracing::warn!("log tail cut: {t}");
    }
    let replay = Arc::new(replay);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let opts = ServerOptions {
        listen: a.listen,
        metrics: a.metrics_listen,
        shm: a.shm.clone(),
        snapshot_every: (a.snapshot_every > 0).then(|| Duration::from_secs(a.snapshot_every)),
        uds: a.uds.clone(),
    };
    let stop = stop.clone();
    rt.block_on(server::run_with_security(
        replay,
        opts,
        security,
        async move {
            // Ctrl-C or SIGTERM (docker stop, Kubernetes) both stop cleanly with a last snapshot.
            while !stop.requested() {
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
            tracing::info!("shutting down");
        },
    ))
    .map_err(|e| ReplayProcessError::Serve(e.to_string()))
}
