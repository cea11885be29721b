//! `maxent bench act`: `PolicyService.Act` throughput and latency on loopback with 1, 16 and 64
//! concurrent clients (by default), each through unary `Act` calls and through `ActStream`.
//! Each client is a tokio task with a connection of its own that acts back to back with
//! `--batch` observations per request, one request at a time (as an actor that needs this
//! action before its next observation): a unary client calls `Act`, a streaming client keeps
//! one `ActStream` open and sends its next request when the answer to the last one came.
//! After a warm-up, each client count is measured for `--seconds`. Reported per client count: actions/s (rows acted
//! on per second, over all clients), p50/p99 of the call latency in µs, and, for the in-process
//! server, the mean rows per forward pass (how well concurrent calls were batched).
//!
//! Without `--addr` it starts a server in this process, on a port of its own and on a Unix
//! socket in the temp directory, serving a fresh (untrained) Pendulum-v1 policy of the
//! preset's shape; `--transports` picks which of the two the clients connect through (both by
//! default: loopback TCP, then the socket, whose calls spend less time in the kernel). With
//! `--addr`, the URL says (`http://HOST:PORT` or `unix:PATH`).

use crate::bench::percentile;
use anyhow::{Context, Result};
use maxent_core::rng::Rng;
use maxent_core::sac::Sac;
use maxent_learner::inference::InferenceConfig;
use maxent_proto::v1::policy_service_client::PolicyServiceClient;
use maxent_proto::v1::ActRequest;
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct ActBenchArgs {
    /// A running policy server (http://HOST:PORT or unix:PATH) instead of one in this process.
    #[arg(long)]
    pub addr: Option<String>,
    /// Concurrent clients, comma-separated.
    #[arg(long, default_value = "1,16,64", value_delimiter = ',')]
    pub clients: Vec<usize>,
    /// Observations per Act call.
    #[arg(long, default_value_t = 1)]
    pub batch: u32,
    /// How clients act, comma-separated: `unary` (Act calls), `stream` (one ActStream each).
    #[arg(long, default_value = "unary,stream", value_delimiter = ',')]
    pub modes: Vec<Mode>,
    /// In-process server: how clients connect, comma-separated: `tcp` (loopback), `uds` (the
    /// server's Unix socket). Ignored with --addr.
    #[arg(long, default_value = "tcp,uds", value_delimiter = ',')]
    pub transports: Vec<Transport>,
    /// Seconds measured per client count (after a warm-up of a quarter of it).
    #[arg(long, default_value_t = 3.0)]
    pub seconds: f64,
    /// Deterministic actions instead of samples.
    #[arg(long)]
    pub deterministic: bool,
    /// Worker threads of the clients' tokio runtime.
    #[arg(long, default_value_t = 1)]
    pub client_threads: usize,
    /// In-process server: threads handling gRPC calls (as `maxent serve`'s default).
    #[arg(long, default_value_t = 2)]
    pub server_threads: usize,
    /// In-process server: rows one forward pass takes at most.
    #[arg(long, default_value_t = InferenceConfig::default().max_batch)]
    pub max_batch: usize,
    /// In-process server: longest wait for a batch to fill, in microseconds.
    #[arg(long, default_value_t = InferenceConfig::default().max_wait.as_micros() as u64)]
    pub max_wait_us: u64,
    /// One JSON line per client count.
    #[arg(long)]
    pub json: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    Unary,
    Stream,
}

/// How a client reaches the server.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    /// TCP (loopback for the in-process server).
    Tcp,
    /// A Unix domain socket.
    Uds,
}

impl Transport {
    fn of_url(url: &str) -> Self {
        if url.starts_with("unix:") {
            Self::Uds
        } else {
            Self::Tcp
        }
    }
}

/// What one client count measured.
#[derive(Debug, serde::Serialize)]
struct Measurement {
    mode: Mode,
    transport: Transport,
    clients: usize,
    batch: u32,
    actions_per_s: f64,
    calls_per_s: f64,
    p50_us: f64,
    p99_us: f64,
    errors: u64,
    /// Mean rows per forward pass on the in-process server (absent for --addr).
    #[serde(skip_serializing_if = "Option::is_none")]
    rows_per_forward: Option<f64>,
}

/// A PolicyService client on a connection of its own, sending `MAXENT_AUTH_TOKEN` (and
/// trusting `MAXENT_TLS_CA` for https://) as every maxent client does, so a server with a token
/// can be measured too.
async fn policy_client(
    url: &str,
) -> Result<PolicyServiceClient<maxent_proto::serving::AuthChannel>> {
    let sec = maxent_proto::serving::ClientSecurity::from_env();
    let channel = maxent_proto::serving::endpoint(url, &sec)?
        .connect()
        .await
        .with_context(|| format!("connecting to {url}"))?;
    Ok(PolicyServiceClient::with_interceptor(
        channel,
        sec.interceptor()?,
    ))
}

/// One client: calls Act until `end`; returns the latencies (µs) of calls that began after
/// `measure_from`, and the number of failed calls.
async fn client(
    url: String,
    obs: Vec<f32>,
    batch: u32,
    deterministic: bool,
    measure_from: Instant,
    end: Instant,
) -> Result<(Vec<u32>, u64)> {
    let mut c = policy_client(&url).await?;
    let mut lat = Vec::with_capacity(1 << 16);
    let mut errors = 0;
    loop {
        let t = Instant::now();
        if t >= end {
            break;
        }
        let r = c
            .act(ActRequest {
                observations: obs.clone(),
                batch_size: batch,
                deterministic,
            })
            .await;
        let us = t.elapsed().as_micros().min(u32::MAX as u128) as u32;
        match r {
            Ok(_) if t >= measure_from => lat.push(us),
            Ok(_) => {}
            Err(s) => {
                errors += 1;
                if errors == 1 {
                    tracing::warn!("Act failed: {s}");
                }
            }
        }
    }
    Ok((lat, errors))
}

/// One streaming client: one ActStream, a request at a time until `end`; the latencies (µs,
/// request sent to its answer read) of requests sent after `measure_from`, and the errors.
async fn stream_client(
    url: String,
    obs: Vec<f32>,
    batch: u32,
    deterministic: bool,
    measure_from: Instant,
    end: Instant,
) -> Result<(Vec<u32>, u64)> {
    use maxent_proto::v1::ActStreamRequest;
    let mut c = policy_client(&url).await?;
    let (tx, rx) = tokio::sync::mpsc::channel(1);
    let request = |id: u64| ActStreamRequest {
        id,
        request: Some(ActRequest {
            observations: obs.clone(),
            batch_size: batch,
            deterministic,
        }),
    };
    // The first request goes in before the call: a server may send its headers with its first
    // answer only.
    tx.send(request(0)).await?;
    let mut answers = c
        .act_stream(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .context("opening ActStream")?
        .into_inner();
    let mut lat = Vec::with_capacity(1 << 16);
    let mut errors = 0;
    let (mut id, mut t) = (0u64, Instant::now());
    loop {
        let a = answers
            .message()
            .await
            .context("ActStream")?
            .context("the server ended ActStream")?;
        let us = t.elapsed().as_micros().min(u32::MAX as u128) as u32;
        if a.id != id {
            anyhow::bail!("answer {} to request {id}", a.id);
        }
        if a.code != 0 {
            errors += 1;
            if errors == 1 {
                tracing::warn!("ActStream request failed: {}", a.message);
            }
        } else if t >= measure_from {
            lat.push(us);
        }
        t = Instant::now();
        if t >= end {
            break;
        }
        id += 1;
        tx.send(request(id)).await?;
    }
    Ok((lat, errors))
}

pub fn run(a: ActBenchArgs) -> Result<()> {
    // The URLs the clients use, in order: the given server's, or the in-process server's TCP
    // and Unix-socket URLs as --transports asks.
    let (urls, server) = match &a.addr {
        Some(u) => (vec![u.clone()], None),
        None => {
            let env = "Pendulum-v1";
            let e = maxent_core::env::make(env)?;
            let cfg = maxent_learner::preset::sac_for(env).map_err(anyhow::Error::msg)?;
            let sac = Sac::new(
                cfg,
                &e.observation_space(),
                &e.action_space(),
                &mut Rng::seed(0),
                &candle_core::Device::Cpu,
            )?;
            let inference = InferenceConfig {
                max_batch: a.max_batch,
                max_wait: Duration::from_micros(a.max_wait_us),
                ..InferenceConfig::default()
            };
            let uds = a.transports.contains(&Transport::Uds).then(|| {
                std::env::temp_dir().join(format!("maxent-bench-act-{}.sock", std::process::id()))
            });
            let opts = maxent_learner::server::ServerOptions {
                inference,
                threads: a.server_threads,
                uds,
                ..Default::default()
            };
            let h = crate::serve_cmd::serve_policy(
                "127.0.0.1:0".parse().expect("addr"),
                &sac,
                env,
                opts,
            )?;
            let mut urls = Vec::new();
            for t in &a.transports {
                let u = match t {
                    Transport::Tcp => h.url(),
                    Transport::Uds => h.uds_url().context("the server has no Unix socket")?,
                };
                if !urls.contains(&u) {
                    urls.push(u);
                }
            }
            (urls, Some(h))
        }
    };
    let url = urls.first().context("--transports is empty")?.clone();
    let obs_dim = {
        let mut c = maxent_proto::weights_grpc::PolicyClient::connect(&url)?;
        let spec = c.spec(Duration::from_secs(5)).context("GetSpec")?;
        let space = spec
            .observation_space
            .as_ref()
            .context("the server's spec has no observation space")?;
        match maxent_proto::weights_grpc::space_from_wire(space).map_err(anyhow::Error::msg)? {
            maxent_core::space::Space::Box { low, .. } => low.len(),
            maxent_core::space::Space::Discrete { .. } => 1,
        }
    };
    let mut rng = Rng::seed(1);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(a.client_threads.max(1))
        .enable_all()
        .build()?;
    let mut runs = Vec::new();
    for u in &urls {
        for &m in &a.modes {
            runs.extend(a.clients.iter().map(|&n| (u, m, n)));
        }
    }
    for (url, mode, n) in runs {
        let n = n.max(1);
        let before = server.as_ref().map(|h| h.inference_stats());
        let warm = Duration::from_secs_f64(a.seconds * 0.25);
        let measure = Duration::from_secs_f64(a.seconds);
        let start = Instant::now();
        let (measure_from, end) = (start + warm, start + warm + measure);
        let tasks: Vec<_> = (0..n)
            .map(|_| {
                let obs = rng.normal_vec_f32(obs_dim * a.batch as usize);
                let (u, b, det) = (url.clone(), a.batch, a.deterministic);
                match mode {
                    Mode::Unary => rt.spawn(client(u, obs, b, det, measure_from, end)),
                    Mode::Stream => rt.spawn(stream_client(u, obs, b, det, measure_from, end)),
                }
            })
            .collect();
        let mut lat = Vec::new();
        let mut errors = 0;
        for t in tasks {
            let (l, e) = rt.block_on(t)??;
            lat.extend(l);
            errors += e;
        }
        let after = server.as_ref().map(|h| h.inference_stats());
        lat.sort_unstable();
        let calls_per_s = lat.len() as f64 / measure.as_secs_f64();
        let rows_per_forward = match (before, after) {
            (Some(b), Some(a)) if a.forward_passes > b.forward_passes => {
                Some((a.rows - b.rows) as f64 / (a.forward_passes - b.forward_passes) as f64)
            }
            _ => None,
        };
        let m = Measurement {
            mode,
            transport: Transport::of_url(url),
            clients: n,
            batch: a.batch,
            actions_per_s: calls_per_s * a.batch as f64,
            calls_per_s,
            p50_us: percentile(&lat, 0.5),
            p99_us: percentile(&lat, 0.99),
            errors,
            rows_per_forward,
        };
        if a.json {
            println!("{}", serde_json::to_string(&m)?);
        } else {
            println!(
                "{:>6} {:>3} {:>3} clients × batch {}: {:>9.0} actions/s, p50 {:>6.0} µs, p99 {:>6.0} µs{}{}",
                format!("{:?}", m.mode).to_lowercase(),
                format!("{:?}", m.transport).to_lowercase(),
                m.clients,
                m.batch,
                m.actions_per_s,
                m.p50_us,
                m.p99_us,
                m.rows_per_forward
                    .map(|r| format!(", {r:.1} rows/forward"))
                    .unwrap_or_default(),
                if m.errors > 0 {
                    format!(", {} errors", m.errors)
                } else {
                    String::new()
                }
            );
        }
    }
    drop(rt);
    if let Some(h) = server {
        h.shutdown();
    }
    Ok(())
}
