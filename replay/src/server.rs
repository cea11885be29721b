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
use maxent_proto::metrics::{Counter, Metrics};
use maxent_proto::serving::{self, Security, ServingStatus};
use maxent_proto::v1::replay_service_server::ReplayServiceServer;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

/// Where the process listens.
#[derive(Clone, Debug)]
pub struct ServerOptions {
    pub listen: SocketAddr,
    pub metrics: Option<SocketAddr>,
    pub shm: Option<String>,
    /// Between background snapshots (`None`: only on request and at shutdown).
    pub snapshot_every: Option<Duration>,
    /// Also serve gRPC on this Unix domain socket (`unix:PATH` for clients on this host, e.g.
    /// Python actors): the same services and token, no TLS, the file's mode 0660 (see
    /// `maxent_proto::serving::UnixSocket`). Removed at shutdown.
    pub uds: Option<std::path::PathBuf>,
}

/// The limit on one gRPC message (a large sampled batch or insert).
pub const MAX_MESSAGE_BYTES: usize = 256 << 20;

/// The service's Prometheus metrics (on the shared layer, `maxent_proto::metrics`): per-table
/// sizes, counters and rate-limiter waits, and the log positions, read from the service at
/// every scrape.
pub fn metrics(replay: Arc<Replay>) -> Metrics {
    let m = Metrics::new();
    let size = m.gauge_family("maxent_replay_size", "Transitions held.");
    let capacity = m.gauge_family("maxent_replay_capacity", "Table capacity.");
    let inserted = m.counter_family("maxent_replay_inserted_total", "Transitions inserted.");
    let sampled = m.counter_family("maxent_replay_sampled_total", "Transitions sampled.");
    let insert_waits = m.counter_family(
        "maxent_replay_limiter_insert_waits_total",
        "Inserts that waited for the rate limiter.",
    );
    let sample_waits = m.counter_family(
        "maxent_replay_limiter_sample_waits_total",
        "Samples that waited for the rate limiter.",
    );
    let timeouts = m.counter_family(
        "maxent_replay_limiter_timeouts_total",
        "Calls that reached their deadline while blocked.",
    );
    let duplicates = m.counter(
        "maxent_replay_duplicate_inserts_total",
        "Tagged inserts acknowledged as duplicates (resends of a batch already stored).",
    );
    let wal = m.gauge(
        "maxent_replay_wal_seq",
        "Last write-ahead-log sequence number.",
    );
    let snapshot = m.gauge(
        "maxent_replay_snapshot_seq",
        "Log sequence number covered by the last snapshot.",
    );
    m.on_scrape(move || {
        for i in replay.info() {
            let l = vec![("table".to_string(), i.name.clone())];
            size.get_or_create(&l).set(i.size as f64);
            capacity.get_or_create(&l).set(i.capacity as f64);
            set_counter(&inserted.get_or_create(&l), i.inserted);
            set_counter(&sampled.get_or_create(&l), i.sampled);
            set_counter(&insert_waits.get_or_create(&l), i.waits.insert_waits);
            set_counter(&sample_waits.get_or_create(&l), i.waits.sample_waits);
            set_counter(
                &timeouts.get_or_create(&l),
                i.waits.insert_timeouts + i.waits.sample_timeouts,
            );
        }
        set_counter(&duplicates, replay.duplicate_inserts());
        wal.set(replay.wal_seq() as f64);
        snapshot.set(replay.last_snapshot_seq() as f64);
    });
    m
}

/// Raises a counter to `v` (counts read from the service only grow).
fn set_counter(c: &Counter, v: u64) {
    let now = c.get();
    if v > now {
        c.inc_by(v - now);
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
    // Settings first: a bad certificate or an exposed address without a token fails the
    // start, before anything is bound or spawned.
    let builder = serving::builder(&sec)?;
    serving::check_exposure(opts.listen, &sec).map_err(|e| e.to_string())?;
    // The Unix socket next, before anything is spawned (its file goes when `uds` drops).
    let (uds_file, uds_listener) = match &opts.uds {
        Some(path) => {
            let (bound, l) = serving::UnixSocket::bind(path)
                .map_err(|e| format!("replay gRPC on unix:{}: {e}", path.display()))?;
            (Some(bound), Some(l))
        }
        None => (None, None),
    };
    let tls = sec.tls.is_some();
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let mut tasks = Vec::new();
    if let Some(addr) = opts.metrics {
        let bound = metrics(replay.clone()).serve(addr)?;
        tracing::info!(%bound, "metrics endpoint");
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
    // The token is checked on the headers before a body is decoded (Info stays open), and
    // again inside each handler.
    let auth = sec.clone();
    let grpc = ReplayServiceServer::new(ReplayGrpc::new(replay.clone()).with_security(sec))
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let grpc = serving::authenticated(grpc, &auth, &["Info"]);
    // TCP_NODELAY: without it, small acks wait for delayed ACKs (~40 ms per call on Linux).
    let incoming =
        tonic::transport::server::TcpIncoming::bind(opts.listen)?.with_nodelay(Some(true));
    tracing::info!(addr = %incoming.local_addr()?, tls, "replay gRPC listening");
    if let Some(b) = &uds_file {
        tracing::info!(path = %b.path().display(), "replay gRPC listening on a Unix socket too");
    }
    let (health_reporter, health) = serving::health(&[SERVICE_NAME]).await;
    let r = replay.clone();
    let (draining_tx, draining_rx) = tokio::sync::oneshot::channel::<()>();
    let (closing_tx, mut closing_rx) = tokio::sync::watch::channel(false);
    let routes = |mut b: tonic::transport::Server| {
        b.add_service(health.clone())
            .add_service(serving::reflection())
            .add_service(serving::reflection_v1alpha())
            .add_service(grpc.clone())
    };
    let tcp = routes(builder).serve_with_incoming_shutdown(incoming, async move {
        shutdown.await;
        let _ = closing_tx.send(true);
        for name in ["", SERVICE_NAME] {
            health_reporter
                .set_service_status(name, ServingStatus::NotServing)
                .await;
        }
        // Blocked calls return UNAVAILABLE so the server can drain.
        r.close();
        let _ = draining_tx.send(());
    });
    let unix = serving::serve_unix(uds_listener, routes, async move {
        let _ = closing_rx.wait_for(|c| *c).await;
    });
    let serve = async { tokio::join!(tcp, unix) };
    tokio::pin!(serve);
    // An idle client connection can hold a graceful drain open for good: give it a bound, so
    // the final snapshot below always happens.
    tokio::select! {
        (tcp, unix) = &mut serve => {
            if let Err(e) = unix {
                tracing::error!("replay gRPC on the Unix socket failed: {e}");
            }
            tcp?
        }
        _ = async {
            let _ = draining_rx.await;
            tokio::time::sleep(DRAIN_LIMIT).await;
        } => tracing::warn!("gRPC connections did not drain in {DRAIN_LIMIT:?}; closing them"),
    }
    drop(uds_file);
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
