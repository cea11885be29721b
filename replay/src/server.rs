//! Runs the replay service as a process: the gRPC server, the shared-memory server, a
//! Prometheus metrics endpoint, periodic snapshots and log syncs, and a clean shutdown that
//! writes a last snapshot.
//!
//! Next to `maxent.v1.ReplayService` the gRPC port serves the standard health service
//! (`grpc.health.v1.Health`: `""` and `maxent.v1.ReplayService` SERVING, NOT_SERVING once
//! shutdown starts) and server reflection (v1 and v1alpha), so grpcurl and probes can list and
//! call it. [`run_with_security`] adds a bearer token (see `grpc`) and TLS; [`run`] is open.

use crate::grpc::ReplayGrpc;
use crate::service::Replay;
use maxent_proto::serving::{self, Security, ServingStatus};
use maxent_proto::v1::replay_service_server::ReplayServiceServer;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// Where the process listens.
#[derive(Clone, Debug)]
pub struct ServerOptions {
    pub listen: SocketAddr,
    pub metrics: Option<SocketAddr>,
    pub shm: Option<String>,
    /// Between background snapshots (`None`: only on request and at shutdown).
    pub snapshot_every: Option<Duration>,
}

/// The limit on one gRPC message (a large sampled batch or insert).
pub const MAX_MESSAGE_BYTES: usize = 256 << 20;

/// Prometheus text exposition of the service's state.
pub fn metrics_text(replay: &Replay) -> String {
    let mut out = String::new();
    let mut metric = |name: &str, help: &str, kind: &str, rows: Vec<(String, f64)>| {
        out.push_str(&format!("# HELP {name} {help}\n# TYPE {name} {kind}\n"));
        for (labels, v) in rows {
            out.push_str(&format!("{name}{labels} {v}\n"));
        }
    };
    let info = replay.info();
    let per = |f: &dyn Fn(&crate::limiter::LimiterInfo) -> f64| -> Vec<(String, f64)> {
        info.iter()
            .map(|i| (format!("{{table=\"{}\"}}", i.name), f(i)))
            .collect()
    };
    metric(
        "maxent_replay_size",
        "Transitions held.",
        "gauge",
        per(&|i| i.size as f64),
    );
    metric(
        "maxent_replay_capacity",
        "Table capacity.",
        "gauge",
        per(&|i| i.capacity as f64),
    );
    metric(
        "maxent_replay_inserted_total",
        "Transitions inserted.",
        "counter",
        per(&|i| i.inserted as f64),
    );
    metric(
        "maxent_replay_sampled_total",
        "Transitions sampled.",
        "counter",
        per(&|i| i.sampled as f64),
    );
    metric(
        "maxent_replay_limiter_insert_waits_total",
        "Inserts that waited for the rate limiter.",
        "counter",
        per(&|i| i.waits.insert_waits as f64),
    );
    metric(
        "maxent_replay_limiter_sample_waits_total",
        "Samples that waited for the rate limiter.",
        "counter",
        per(&|i| i.waits.sample_waits as f64),
    );
    metric(
        "maxent_replay_limiter_timeouts_total",
        "Calls that reached their deadline while blocked.",
        "counter",
        per(&|i| (i.waits.insert_timeouts + i.waits.sample_timeouts) as f64),
    );
    metric(
        "maxent_replay_wal_seq",
        "Last write-ahead-log sequence number.",
        "gauge",
        vec![(String::new(), replay.wal_seq() as f64)],
    );
    metric(
        "maxent_replay_snapshot_seq",
        "Log sequence number covered by the last snapshot.",
        "gauge",
        vec![(String::new(), replay.last_snapshot_seq() as f64)],
    );
    out
}

/// Serves `GET /metrics` (any path, in fact) on `addr` until the task is dropped.
pub async fn serve_metrics(replay: Arc<Replay>, addr: SocketAddr) -> std::io::Result<()> {
    let listener = tokio::net::TcpListener::bind(addr).await?;
    tracing::info!(%addr, "metrics endpoint");
    loop {
        let (mut sock, _) = listener.accept().await?;
        let replay = replay.clone();
        tokio::spawn(async move {
            let mut buf = [0u8; 1024];
            // Read (part of) the request; the answer does not depend on it.
            let _ = tokio::time::timeout(Duration::from_secs(2), sock.read(&mut buf)).await;
            let body = metrics_text(&replay);
            let head = format!(
                "HTTP/1.1 200 OK\r\nContent-Type: text/plain; version=0.0.4\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                body.len()
            );
            let _ = sock.write_all(head.as_bytes()).await;
            let _ = sock.write_all(body.as_bytes()).await;
        });
    }
}

/// How long a stopping server waits for gRPC connections to close by themselves.
const DRAIN_LIMIT: std::time::Duration = std::time::Duration::from_secs(2);

/// The gRPC service name health reports for.
pub const SERVICE_NAME: &str = "maxent.v1.ReplayService";

/// Runs every server of the process until `shutdown` completes, then snapshots and closes.
/// No token, plain TCP: [`run_with_security`] with `Security::default()`.
pub async fn run(
    replay: Arc<Replay>,
    opts: ServerOptions,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> anyhow_like::Result<()> {
    run_with_security(replay, opts, Security::default(), shutdown).await
}

/// As [`run`], with the gRPC port secured by `sec`: TLS when `sec.tls` is set, and
/// `sec.token` required by every replay RPC but `Info` when set. The shm server is unchanged
/// (same host only; no auth).
pub async fn run_with_security(
    replay: Arc<Replay>,
    opts: ServerOptions,
    sec: Security,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> anyhow_like::Result<()> {
    // Settings first: a bad certificate fails the start, before anything is spawned.
    let mut builder = serving::builder(&sec)?;
    serving::warn_if_exposed(opts.listen, &sec);
    let tls = sec.tls.is_some();
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let mut tasks = Vec::new();
    if let Some(addr) = opts.metrics {
        let r = replay.clone();
        tasks.push(tokio::spawn(async move {
            if let Err(e) = serve_metrics(r, addr).await {
                tracing::error!("metrics endpoint: {e}");
            }
        }));
    }
    {
        // Log syncs (sample counts) and periodic snapshots.
        let r = replay.clone();
        let every = opts.snapshot_every;
        let mut stop = stop_rx.clone();
        tasks.push(tokio::spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_millis(200));
            let mut last_snapshot = tokio::time::Instant::now();
            loop {
                tokio::select! {
                    _ = tick.tick() => {}
                    _ = stop.changed() => break,
                }
                let r2 = r.clone();
                let snap = every.is_some_and(|e| last_snapshot.elapsed() >= e);
                if snap {
                    last_snapshot = tokio::time::Instant::now();
                }
                let res = tokio::task::spawn_blocking(move || {
                    r2.sync()?;
                    if snap {
                        r2.checkpoint(false)?;
                    }
                    Ok::<_, crate::error::ReplayError>(())
                })
                .await;
                if let Ok(Err(e)) = res {
                    tracing::warn!("background sync/snapshot: {e}");
                }
            }
        }));
    }
    let shm_thread = match &opts.shm {
        Some(name) => Some(crate::shm_server::spawn(replay.clone(), name)?),
        None => None,
    };
    let grpc = ReplayServiceServer::new(ReplayGrpc::new(replay.clone()).with_security(sec))
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    // TCP_NODELAY: without it, small acks wait for delayed ACKs (~40 ms per call on Linux).
    let incoming =
        tonic::transport::server::TcpIncoming::bind(opts.listen)?.with_nodelay(Some(true));
    tracing::info!(addr = %incoming.local_addr()?, tls, "replay gRPC listening");
    let (health_reporter, health) = serving::health(&[SERVICE_NAME]).await;
    let r = replay.clone();
    let (draining_tx, draining_rx) = tokio::sync::oneshot::channel::<()>();
    let serve = builder
        .add_service(health)
        .add_service(serving::reflection())
        .add_service(serving::reflection_v1alpha())
        .add_service(grpc)
        .serve_with_incoming_shutdown(incoming, async move {
            shutdown.await;
            for name in ["", SERVICE_NAME] {
                health_reporter
                    .set_service_status(name, ServingStatus::NotServing)
                    .await;
            }
            // Blocked calls return UNAVAILABLE so the server can drain.
            r.close();
            let _ = draining_tx.send(());
        });
    tokio::pin!(serve);
    // An idle client connection can hold a graceful drain open for good: give it a bound, so
    // the final snapshot below always happens.
    tokio::select! {
        res = &mut serve => res?,
        _ = async {
            let _ = draining_rx.await;
            tokio::time::sleep(DRAIN_LIMIT).await;
        } => tracing::warn!("gRPC connections did not drain in {DRAIN_LIMIT:?}; closing them"),
    }
    let _ = stop_tx.send(true);
    for t in tasks {
        t.abort();
    }
    if let Some(s) = shm_thread {
        s.stop();
    }
    let r = replay.clone();
    tokio::task::spawn_blocking(move || r.checkpoint(true)).await??;
    tracing::info!("replay stopped after a final snapshot");
    Ok(())
}

/// A boxed error for the process layer.
pub mod anyhow_like {
    pub type Result<T> = std::result::Result<T, Box<dyn std::error::Error + Send + Sync>>;
}
