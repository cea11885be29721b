//! The gRPC face of the replay service (`maxent.v1.ReplayService`): each RPC converts and checks
//! its input, runs the blocking [`Replay`] operation on tokio's blocking pool, and maps errors
//! to statuses that say what was wrong.
//!
//! Auth: when the server has a bearer token ([`Security`]), every RPC except `Info` needs it
//! (`UNAUTHENTICATED` otherwise, with a message saying what was missing or wrong). `Insert`,
//! `UpdatePriorities`, `Checkpoint` and `SetLimits` change state plainly; `Sample` and
//! `SampleStream` do too — each sample advances the rate limiter's samples-per-insert count,
//! so an anonymous sampler could stall the learner or unblock inserters, and it reads the
//! stored data. `Info` only reads counters and stays open, like health and reflection, so
//! `maxent status` and probes work without credentials. The shm transport has no auth.

use crate::error::{effective_timeout, ReplayError};
use crate::limiter::RateLimiterConfig;
use crate::producers::ProducerTag;
use crate::service::{Replay, Sampled};
use maxent_proto::convert::{f32_to_bytes, from_wire, to_wire};
use maxent_proto::serving::Security;
use maxent_proto::v1::replay_service_server::ReplayService;
use maxent_proto::v1::*;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

/// Insert requests being decoded, waiting or writing, across all streams; past this the
/// service answers RESOURCE_EXHAUSTED instead of queueing, so memory stays bounded.
pub const MAX_INFLIGHT_INSERTS: usize = 256;

/// `SampleStream`s open at once: each holds a blocking thread for its lifetime, so past this
/// a new one gets RESOURCE_EXHAUSTED instead of another thread.
pub const MAX_SAMPLE_STREAMS: usize = 64;

/// The gRPC service over a shared [`Replay`].
#[derive(Clone)]
pub struct ReplayGrpc {
    replay: Arc<Replay>,
    inflight: Arc<tokio::sync::Semaphore>,
    streams: Arc<tokio::sync::Semaphore>,
    security: Arc<Security>,
}

impl ReplayGrpc {
    /// An open service (no token).
    pub fn new(replay: Arc<Replay>) -> Self {
        Self {
            replay,
            inflight: Arc::new(tokio::sync::Semaphore::new(MAX_INFLIGHT_INSERTS)),
            streams: Arc::new(tokio::sync::Semaphore::new(MAX_SAMPLE_STREAMS)),
            security: Arc::new(Security::default()),
        }
    }

    /// Requiring `sec.token` (when set) on every RPC but `Info`.
    pub fn with_security(mut self, sec: Security) -> Self {
        self.security = Arc::new(sec);
        self
    }

    #[allow(clippy::result_large_err)]
    fn authorize<T>(&self, req: &Request<T>) -> Result<(), Status> {
        self.security.check(req)
    }
}

/// The client's deadline from the `grpc-timeout` header ("100m", "5S", …), if any.
pub fn grpc_timeout<T>(req: &Request<T>) -> Option<Duration> {
    let v = req.metadata().get("grpc-timeout")?.to_str().ok()?;
    let (num, unit) = v.split_at(v.len().checked_sub(1)?);
    let n: u64 = num.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n * 3600),
        "M" => Duration::from_secs(n * 60),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ReplayError> + Send + 'static,
) -> Result<T, Status> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| Status::internal(format!("worker failed: {e}")))?
        .map_err(Status::from)
}

pub fn sample_response(s: Sampled) -> SampleResponse {
    SampleResponse {
        weights: if s.batch.weights.is_empty() {
            Vec::new()
        } else {
            f32_to_bytes(&s.batch.weights)
        },
        batch: Some(to_wire(&s.batch)),
        keys: s.info.keys,
        probabilities: s.info.probabilities,
    }
}

/// Converts a request's batch, with a clear INVALID_ARGUMENT when it is missing or malformed.
pub fn request_batch(
    batch: Option<&TransitionBatch>,
) -> Result<maxent_core::batch::Batch, ReplayError> {
    let w = batch.ok_or_else(|| ReplayError::InvalidArgument("request has no batch".into()))?;
    from_wire(w).map_err(|e| ReplayError::InvalidArgument(format!("bad batch: {e}")))
}

pub fn limits_from(r: &SetLimitsRequest) -> Result<RateLimiterConfig, ReplayError> {
    let min = r.min_size_to_sample as usize;
    if r.samples_per_insert > 0.0 {
        RateLimiterConfig::sample_to_insert_ratio(r.samples_per_insert, min, r.error_buffer)
            .map_err(|e| ReplayError::InvalidArgument(e.to_string()))
    } else {
        Ok(RateLimiterConfig::min_size(min))
    }
}

pub fn info_response(replay: &Replay) -> InfoResponse {
    InfoResponse {
        tables: replay
            .info()
            .into_iter()
            .map(|i| {
                let spec = replay
                    .table_configs()
                    .find(|c| c.name == i.name)
                    .map(|c| (c.obs_dim as u32, c.act_dim as u32))
                    .unwrap_or_default();
                TableInfo {
                    name: i.name.clone(),
                    obs_dim: spec.0,
                    act_dim: spec.1,
                    capacity: i.capacity as u64,
                    size: i.size as u64,
                    inserted: i.inserted,
                    sampled: i.sampled,
                    sampler: serde_json::to_string(&i.sampler).unwrap_or_default(),
                    episodes: i.inserts.episodes,
                    episode_return_mean: i.inserts.episode_return_mean,
                    episode_length_mean: i.inserts.episode_length_mean,
                    insert_policy_lag_mean: i.inserts.policy_lag_mean,
                    limiter: Some(RateLimiterInfo {
                        min_size_to_sample: i.config.min_size_to_sample as u64,
                        samples_per_insert: i.config.samples_per_insert.unwrap_or(0.0),
                        min_diff: i.config.min_diff,
                        max_diff: i.config.max_diff,
                        current_diff: i.diff.unwrap_or(0.0),
                        insert_waits: i.waits.insert_waits,
                        sample_waits: i.waits.sample_waits,
                        timeouts: i.waits.insert_timeouts + i.waits.sample_timeouts,
                    }),
                }
            })
            .collect(),
        wal_seq: replay.wal_seq(),
        last_snapshot_seq: replay.last_snapshot_seq(),
    }
}

/// One insert request, on either transport: the batch with its producer tag, if any.
pub(crate) fn insert(
    replay: &Replay,
    r: &InsertRequest,
    timeout: Option<Duration>,
) -> Result<InsertResponse, ReplayError> {
    let (response, wait_for) = insert_staged(replay, r, timeout)?;
    replay.wait_durable(wait_for)?;
    crash_after_durable_if_asked();
    Ok(response)
}

/// [`insert`] without waiting for the log: the answer, and the log seq that must be durable
/// ([`Replay::wait_durable`], then [`crash_after_durable_if_asked`]) before it is sent.
pub(crate) fn insert_staged(
    replay: &Replay,
    r: &InsertRequest,
    timeout: Option<Duration>,
) -> Result<(InsertResponse, u64), ReplayError> {
    let batch = request_batch(r.batch.as_ref())?;
    let tag = (!r.producer.is_empty()).then(|| ProducerTag {
        id: r.producer.clone(),
        epoch: r.epoch,
        seq: r.producer_seq,
    });
    if tag.is_none() && (r.epoch != 0 || r.producer_seq != 0) {
        return Err(ReplayError::InvalidArgument(
            "epoch and producer_seq given without a producer".into(),
        ));
    }
    let staged = replay.insert_tagged_staged(&r.table, &batch, tag.as_ref(), timeout)?;
    let done = staged.inserted;
    Ok((
        InsertResponse {
            request_id: r.request_id,
            seq: done.seq,
            inserted: if done.duplicate {
                0
            } else {
                batch.len() as u32
            },
            duplicate: done.duplicate,
        },
        staged.wait_for,
    ))
}

/// Fault injection for the delivery tests: with `MAXENT_FAULT_ABORT_AFTER_DURABLE=N` in its
/// environment the process aborts right after its Nth insert is durable and before that insert
/// is acknowledged: the one crash that makes an at-least-once producer store a batch twice.
pub(crate) fn crash_after_durable_if_asked() {
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::sync::OnceLock;
    static AT: OnceLock<Option<u64>> = OnceLock::new();
    static DONE: AtomicU64 = AtomicU64::new(0);
    let at = AT.get_or_init(|| {
        std::env::var("MAXENT_FAULT_ABORT_AFTER_DURABLE")
            .ok()
            .and_then(|v| v.parse().ok())
    });
    if let Some(at) = *at {
        if DONE.fetch_add(1, Ordering::SeqCst) + 1 == at {
            tracing::error!("MAXENT_FAULT_ABORT_AFTER_DURABLE={at}: aborting before the ack");
            std::process::abort();
        }
    }
}

/// The status of an insert refused because too many are in flight.
fn overloaded() -> Status {
    Status::resource_exhausted(format!(
        "replay overloaded: {MAX_INFLIGHT_INSERTS} inserts in flight; retry with backoff"
    ))
}

type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send>>;

#[tonic::async_trait]
impl ReplayService for ReplayGrpc {
    type InsertStream = BoxStream<InsertResponse>;
    type SampleStreamStream = BoxStream<SampleResponse>;

    async fn insert(
        &self,
        req: Request<Streaming<InsertRequest>>,
    ) -> Result<Response<Self::InsertStream>, Status> {
        self.authorize(&req)?;
        let grpc = grpc_timeout(&req);
        let mut input = req.into_inner();
        let replay = self.replay.clone();
        let inflight = self.inflight.clone();
        let (tx, rx) = tokio::sync::mpsc::channel(16);
        tokio::spawn(async move {
            while let Some(msg) = input.next().await {
                let permit = inflight.clone().try_acquire_owned();
                let result = match (msg, permit) {
                    (Err(e), _) => Err(e),
                    (Ok(_), Err(_)) => Err(overloaded()),
                    (Ok(r), Ok(_permit)) => {
                        let replay = replay.clone();
                        let timeout = effective_timeout(r.timeout_ms, grpc);
                        blocking(move || insert(&replay, &r, timeout)).await
                    }
                };
                let failed = result.is_err();
                if tx.send(result).await.is_err() || failed {
                    break;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn insert_batch(
        &self,
        req: Request<InsertRequest>,
    ) -> Result<Response<InsertResponse>, Status> {
        self.authorize(&req)?;
        let timeout = effective_timeout(req.get_ref().timeout_ms, grpc_timeout(&req));
        let _permit = self
            .inflight
            .clone()
            .try_acquire_owned()
            .map_err(|_| overloaded())?;
        let r = req.into_inner();
        let replay = self.replay.clone();
        Ok(Response::new(
            blocking(move || insert(&replay, &r, timeout)).await?,
        ))
    }

    async fn sample(
        &self,
        req: Request<SampleRequest>,
    ) -> Result<Response<SampleResponse>, Status> {
        self.authorize(&req)?;
        let timeout = effective_timeout(req.get_ref().timeout_ms, grpc_timeout(&req));
        let r = req.into_inner();
        let replay = self.replay.clone();
        let newest = (r.newest > 0).then_some(r.newest as usize);
        let s = blocking(move || {
            replay.sample_newest(&r.table, r.batch_size as usize, newest, timeout)
        })
        .await?;
        Ok(Response::new(sample_response(s)))
    }

    async fn sample_stream(
        &self,
        req: Request<SampleStreamRequest>,
    ) -> Result<Response<Self::SampleStreamStream>, Status> {
        self.authorize(&req)?;
        let r = req.into_inner();
        if r.batch_size == 0 {
            return Err(Status::invalid_argument("batch_size must be at least 1"));
        }
        // Fail fast on an unknown table rather than on the first read.
        if !self.replay.info().iter().any(|t| t.name == r.table) {
            return Err(ReplayError::UnknownTable(r.table).into());
        }
        let permit = self.streams.clone().try_acquire_owned().map_err(|_| {
            Status::resource_exhausted(format!(
                "{MAX_SAMPLE_STREAMS} SampleStreams are open on this replay: close one, or use Sample"
            ))
        })?;
        let prefetch = r.prefetch.clamp(1, 64) as usize;
        let (tx, rx) = tokio::sync::mpsc::channel(prefetch);
        let replay = self.replay.clone();
        tokio::task::spawn_blocking(move || {
            // Held until the stream's thread ends.
            let _permit = permit;
            let mut sent = 0u64;
            while r.max_batches == 0 || sent < r.max_batches {
                // Short waits, so a cancelled stream is noticed while the limiter blocks.
                match replay.sample(
                    &r.table,
                    r.batch_size as usize,
                    Some(Duration::from_millis(200)),
                ) {
                    Ok(s) => {
                        if tx.blocking_send(Ok(sample_response(s))).is_err() {
                            return;
                        }
                        sent += 1;
                    }
                    Err(ReplayError::DeadlineExceeded(_)) => {
                        if tx.is_closed() {
                            return;
                        }
                    }
                    Err(e) => {
                        let _ = tx.blocking_send(Err(e.into()));
                        return;
                    }
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn update_priorities(
        &self,
        req: Request<UpdatePrioritiesRequest>,
    ) -> Result<Response<UpdatePrioritiesResponse>, Status> {
        self.authorize(&req)?;
        let r = req.into_inner();
        let replay = self.replay.clone();
        let updated = blocking(move || {
            let beta = (r.beta > 0.0).then_some(r.beta);
            replay.update_priorities(&r.table, &r.keys, &r.priorities, beta)
        })
        .await?;
        Ok(Response::new(UpdatePrioritiesResponse {
            updated: updated as u32,
        }))
    }

    async fn info(&self, _req: Request<InfoRequest>) -> Result<Response<InfoResponse>, Status> {
        Ok(Response::new(info_response(&self.replay)))
    }

    async fn checkpoint(
        &self,
        req: Request<CheckpointRequest>,
    ) -> Result<Response<CheckpointResponse>, Status> {
        self.authorize(&req)?;
        let replay = self.replay.clone();
        let done = blocking(move || replay.checkpoint(true)).await?;
        let (covered_seq, path) = done.unwrap_or_default();
        Ok(Response::new(CheckpointResponse {
            covered_seq,
            path: path.display().to_string(),
        }))
    }

    async fn set_limits(
        &self,
        req: Request<SetLimitsRequest>,
    ) -> Result<Response<SetLimitsResponse>, Status> {
        self.authorize(&req)?;
        let r = req.into_inner();
        let cfg = limits_from(&r)?;
        let replay = self.replay.clone();
        blocking(move || replay.set_limits(&r.table, cfg)).await?;
        Ok(Response::new(SetLimitsResponse {}))
    }
}
