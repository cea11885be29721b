//! `ReplayClient`: one blocking client for the replay service over either transport, chosen by
//! URL — `shm://NAME` (iceoryx2, same host) or `http://HOST:PORT` (gRPC). Every call takes a
//! timeout and returns an error when it passes; nothing waits forever on a dead server.
//!
//! Security (gRPC only; shm is same-host and unauthenticated, see `serving`):
//! `ReplayClient::connect(url)` reads `MAXENT_AUTH_TOKEN` (bearer token sent on every call) and
//! `MAXENT_TLS_CA` (CA file for `https://`) from the environment when they are set, so a
//! secured cluster needs no code change; `ReplayClient::connect_with(url, &ClientSecurity)`
//! takes them explicitly and ignores the environment.

use crate::convert::{from_wire, to_wire};
use crate::serving::{BearerToken, ClientSecurity};
use crate::shm::{ShmClient, ShmOptions};
use crate::v1::replay_service_client::ReplayServiceClient;
use crate::v1::{shm_request, shm_response, *};
use maxent_core::batch::Batch;
use prost::Message;
use std::time::{Duration, Instant};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

/// Why a call failed.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The service answered with an error status (same codes on both transports).
    #[error("{code:?}: {message}")]
    Status { code: tonic::Code, message: String },
    /// The service could not be reached (down, restarting) or the call timed out in transit.
    #[error("replay at {url} unreachable: {reason}")]
    Unavailable { url: String, reason: String },
    #[error("bad replay URL {0:?}: use shm://NAME, http://HOST:PORT or unix:PATH")]
    BadUrl(String),
    #[error("malformed response: {0}")]
    BadResponse(String),
    /// The client's TLS or token settings are unusable (unreadable CA file, bad token).
    #[error("client security settings: {0}")]
    Security(String),
}

impl ClientError {
    /// The gRPC code of the failure (`Unavailable` for transport failures).
    pub fn code(&self) -> tonic::Code {
        match self {
            ClientError::Status { code, .. } => *code,
            ClientError::Unavailable { .. } => tonic::Code::Unavailable,
            ClientError::BadUrl(_) => tonic::Code::InvalidArgument,
            ClientError::BadResponse(_) => tonic::Code::Internal,
            ClientError::Security(_) => tonic::Code::InvalidArgument,
        }
    }
}

fn status(s: tonic::Status) -> ClientError {
    // A broken connection (server killed or restarting) surfaces as UNKNOWN "transport error";
    // report it as the UNAVAILABLE it is, so callers retry it like any outage.
    let code = match s.code() {
        tonic::Code::Unknown if s.message().contains("transport error") => tonic::Code::Unavailable,
        c => c,
    };
    ClientError::Status {
        code,
        message: s.message().to_string(),
    }
}

/// A sampled batch with its keys and sampling probabilities.
#[derive(Clone, Debug, Default)]
pub struct SampledBatch {
    pub batch: Batch,
    pub keys: Vec<u64>,
    pub probabilities: Vec<f64>,
}

fn decode_sample(r: SampleResponse) -> Result<SampledBatch, ClientError> {
    let w = r
        .batch
        .ok_or_else(|| ClientError::BadResponse("sample response without batch".into()))?;
    let mut batch = from_wire(&w).map_err(|e| ClientError::BadResponse(e.to_string()))?;
    batch.weights = crate::convert::f32_from_bytes(&r.weights);
    Ok(SampledBatch {
        batch,
        keys: r.keys,
        probabilities: r.probabilities,
    })
}

struct InsertStream {
    tx: tokio::sync::mpsc::Sender<InsertRequest>,
    rx: tonic::Streaming<InsertResponse>,
}

struct GrpcTransport {
    rt: tokio::runtime::Runtime,
    client: ReplayServiceClient<InterceptedService<Channel, BearerToken>>,
    insert: Option<InsertStream>,
    /// To start over on a new connection (see [`GrpcTransport::reconnect`]).
    endpoint: tonic::transport::Endpoint,
    bearer: BearerToken,
}

fn grpc_client(
    rt: &tokio::runtime::Runtime,
    endpoint: &tonic::transport::Endpoint,
    bearer: BearerToken,
) -> ReplayServiceClient<InterceptedService<Channel, BearerToken>> {
    let channel = {
        let _g = rt.enter();
        endpoint.connect_lazy()
    };
    ReplayServiceClient::with_interceptor(channel, bearer)
        .max_decoding_message_size(256 << 20)
        .max_encoding_message_size(256 << 20)
}

impl GrpcTransport {
    /// A new connection for the next call. After an insert that got no answer in time the old
    /// one may be dead without knowing it (a network partition drops packets, no reset comes),
    /// and new calls on it would time out too until TCP gives up, minutes later.
    fn reconnect(&mut self) {
        self.insert = None;
        self.client = grpc_client(&self.rt, &self.endpoint, self.bearer.clone());
    }
}

enum Transport {
    Grpc(Box<GrpcTransport>),
    Shm(ShmClient),
}

/// A client of one replay service.
pub struct ReplayClient {
    url: String,
    transport: Transport,
    next_request: u64,
}

impl ReplayClient {
    /// A client for `url`: `shm://NAME`, `http://HOST:PORT`, `https://HOST:PORT`, or
    /// `unix:PATH` (gRPC on the server's Unix socket, `maxent replay --uds`). Connecting is
    /// lazy: this succeeds while the service is down, and
    /// calls fail with `Unavailable` until it is up. Token and CA come from the environment
    /// (`MAXENT_AUTH_TOKEN`, `MAXENT_TLS_CA`) when set.
    pub fn connect(url: &str) -> Result<Self, ClientError> {
        Self::connect_with(url, &ClientSecurity::from_env())
    }

    /// As [`ReplayClient::connect`], with the token and TLS settings given (the environment is
    /// not read). `https://` URLs trust `sec.ca_cert`, else the host's CA store.
    pub fn connect_with(url: &str, sec: &ClientSecurity) -> Result<Self, ClientError> {
        let transport = if let Some(name) = url.strip_prefix("shm://") {
            let c =
                ShmClient::connect(name, shm_options()).map_err(|e| ClientError::Unavailable {
                    url: url.into(),
                    reason: e.to_string(),
                })?;
            Transport::Shm(c)
        } else if crate::weights_grpc::is_grpc_url(url) {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .map_err(|e| ClientError::Unavailable {
                    url: url.into(),
                    reason: e.to_string(),
                })?;
            if tonic::transport::Endpoint::from_shared(url.to_string()).is_err() {
                return Err(ClientError::BadUrl(url.into()));
            }
            let endpoint = crate::serving::endpoint(url, sec)
                .map_err(|e| ClientError::Security(e.to_string()))?
                .connect_timeout(Duration::from_secs(2))
                .tcp_nodelay(true);
            let bearer = sec
                .interceptor()
                .map_err(|e| ClientError::Security(e.to_string()))?;
            let client = grpc_client(&rt, &endpoint, bearer.clone());
            Transport::Grpc(Box::new(GrpcTransport {
                rt,
                client,
                insert: None,
                endpoint,
                bearer,
            }))
        } else {
            return Err(ClientError::BadUrl(url.into()));
        };
        Ok(Self {
            url: url.into(),
            transport,
            next_request: 1,
        })
    }

    pub fn url(&self) -> &str {
        &self.url
    }
}

/// One shm call; a "would block" answer (the server never waits for its rate limiter on the
/// shared thread) is retried with backoff until `timeout`.
fn shm_call(
    url: &str,
    c: &ShmClient,
    op: shm_request::Op,
    timeout: Duration,
) -> Result<shm_response::Result, ClientError> {
    let req = ShmRequest { op: Some(op) }.encode_to_vec();
    shm_call_encoded(url, c, &req, timeout)
}

/// [`shm_call`] with the request already encoded.
fn shm_call_encoded(
    url: &str,
    c: &ShmClient,
    req: &[u8],
    timeout: Duration,
) -> Result<shm_response::Result, ClientError> {
    let deadline = Instant::now() + timeout;
    let mut backoff = Duration::from_micros(50);
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        let bytes = c
            .call(req, left.max(Duration::from_millis(1)))
            .map_err(|e| ClientError::Unavailable {
                url: url.to_string(),
                reason: e.to_string(),
            })?;
        let resp = ShmResponse::decode(bytes.as_slice())
            .map_err(|e| ClientError::BadResponse(e.to_string()))?;
        match resp.result {
            Some(shm_response::Result::Error(e)) => {
                let code = tonic::Code::from_i32(e.code);
                let now = Instant::now();
                if code == tonic::Code::DeadlineExceeded && now < deadline {
                    std::thread::sleep(backoff.min(deadline - now));
                    backoff = (backoff * 2).min(Duration::from_millis(2));
                    continue;
                }
                return Err(ClientError::Status {
                    code,
                    message: e.message,
                });
            }
            Some(r) => return Ok(r),
            None => return Err(ClientError::BadResponse("empty shm response".into())),
        }
    }
}

/// A batch's producer tag for exactly-once inserts.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ProducerTag {
    /// Stable across the producer's restarts (e.g. "host/actor-3").
    pub producer: String,
    /// New, and larger, each time the producer starts ([`new_epoch`]).
    pub epoch: u64,
    /// The batch's number within the epoch, from 1.
    pub seq: u64,
}

/// An epoch for a producer starting now: microseconds since the Unix epoch, so a restarted
/// producer's is larger than its previous incarnation's (unless the clock went back).
pub fn new_epoch() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(1, |d| d.as_micros() as u64)
        .max(1)
}

impl ReplayClient {
    /// Inserts `batch` into `table`; returns once the service has made it durable.
    pub fn insert(
        &mut self,
        table: &str,
        batch: &Batch,
        timeout: Duration,
    ) -> Result<InsertResponse, ClientError> {
        self.insert_tagged(table, batch, None, timeout)
    }

    /// [`ReplayClient::insert`] with the batch's producer tag: resending the same tag until it
    /// is acknowledged stores the batch exactly once (the ack says `duplicate` for a resend the
    /// service had stored already; see `InsertRequest.producer` in the proto).
    pub fn insert_tagged(
        &mut self,
        table: &str,
        batch: &Batch,
        tag: Option<&ProducerTag>,
        timeout: Duration,
    ) -> Result<InsertResponse, ClientError> {
        let request_id = self.next_request;
        self.next_request += 1;
        let timeout_ms = timeout.as_millis().max(1) as u64;
        let url = self.url.clone();
        match &mut self.transport {
            Transport::Shm(c) => {
                // Encoded straight from the batch (the bytes prost would write; see `wire`).
                let mut req = Vec::new();
                let header = crate::wire::InsertHeader {
                    request_id,
                    timeout_ms,
                    producer: tag.map(|t| (t.producer.as_str(), t.epoch, t.seq)),
                };
                crate::wire::encode_shm_insert(&mut req, table, batch, &header);
                match shm_call_encoded(&url, c, &req, timeout)? {
                    shm_response::Result::Insert(r) => Ok(r),
                    _ => Err(ClientError::BadResponse(
                        "expected an insert response".into(),
                    )),
                }
            }
            Transport::Grpc(g) => {
                let req = InsertRequest {
                    table: table.into(),
                    batch: Some(to_wire(batch)),
                    request_id,
                    timeout_ms,
                    producer: tag.map(|t| t.producer.clone()).unwrap_or_default(),
                    epoch: tag.map_or(0, |t| t.epoch),
                    producer_seq: tag.map_or(0, |t| t.seq),
                };
                let GrpcTransport {
                    rt, client, insert, ..
                } = &mut **g;
                let mut unanswered = false;
                let res = rt.block_on(async {
                    tokio::time::timeout(timeout, async {
                        if insert.is_none() {
                            let (tx, rx) = tokio::sync::mpsc::channel(16);
                            let resp = client
                                .insert(tokio_stream::wrappers::ReceiverStream::new(rx))
                                .await
                                .map_err(status)?;
                            *insert = Some(InsertStream {
                                tx,
                                rx: resp.into_inner(),
                            });
                        }
                        let s = insert.as_mut().expect("stream just opened");
                        s.tx.send(req).await.map_err(|_| ClientError::Unavailable {
                            url: url.clone(),
                            reason: "insert stream closed".into(),
                        })?;
                        match s.rx.message().await {
                            Ok(Some(ack)) if ack.request_id == request_id => Ok(ack),
                            Ok(Some(ack)) => Err(ClientError::BadResponse(format!(
                                "ack for request {} while waiting for {request_id}",
                                ack.request_id
                            ))),
                            Ok(None) => Err(ClientError::Unavailable {
                                url: url.clone(),
                                reason: "insert stream ended".into(),
                            }),
                            Err(e) => Err(status(e)),
                        }
                    })
                    .await
                    .unwrap_or_else(|_| {
                        unanswered = true;
                        Err(ClientError::Status {
                            code: tonic::Code::DeadlineExceeded,
                            message: format!("insert not acknowledged within {timeout:?}"),
                        })
                    })
                });
                if unanswered {
                    g.reconnect();
                } else if res.is_err() {
                    // The stream's state is unknown after a failure: start a new one next time.
                    g.insert = None;
                }
                res.map_err(|e| match e {
                    ClientError::Status { code, message }
                        if code == tonic::Code::Unavailable || code == tonic::Code::Unknown =>
                    {
                        ClientError::Unavailable {
                            url: url.clone(),
                            reason: message,
                        }
                    }
                    e => e,
                })
            }
        }
    }

    /// Samples `n` transitions from `table`, waiting up to `timeout` for the rate limiter.
    pub fn sample(
        &mut self,
        table: &str,
        n: usize,
        timeout: Duration,
    ) -> Result<SampledBatch, ClientError> {
        self.sample_newest(table, n, None, timeout)
    }

    /// [`ReplayClient::sample`] from the `newest` most recently inserted transitions only (a
    /// recency window; `None`: from all held).
    pub fn sample_newest(
        &mut self,
        table: &str,
        n: usize,
        newest: Option<u64>,
        timeout: Duration,
    ) -> Result<SampledBatch, ClientError> {
        let req = SampleRequest {
            table: table.into(),
            batch_size: n as u32,
            timeout_ms: timeout.as_millis().max(1) as u64,
            newest: newest.unwrap_or(0),
        };
        match &mut self.transport {
            Transport::Shm(c) => {
                match shm_call(&self.url, c, shm_request::Op::Sample(req), timeout)? {
                    shm_response::Result::Sample(r) => decode_sample(r),
                    _ => Err(ClientError::BadResponse(
                        "expected a sample response".into(),
                    )),
                }
            }
            Transport::Grpc(g) => {
                let GrpcTransport { rt, client, .. } = &mut **g;
                let mut r = tonic::Request::new(req);
                r.set_timeout(timeout + Duration::from_millis(500));
                let resp = rt.block_on(client.sample(r)).map_err(status)?;
                decode_sample(resp.into_inner())
            }
        }
    }

    fn unary(
        &mut self,
        op: shm_request::Op,
        timeout: Duration,
    ) -> Result<shm_response::Result, ClientError> {
        match &mut self.transport {
            Transport::Shm(c) => shm_call(&self.url, c, op, timeout),
            Transport::Grpc(g) => g.rt.block_on(async {
                let client = &mut g.client;
                use shm_response::Result as R;
                let t = timeout;
                fn req<T>(m: T, t: Duration) -> tonic::Request<T> {
                    let mut r = tonic::Request::new(m);
                    r.set_timeout(t);
                    r
                }
                Ok(match op {
                    shm_request::Op::Info(m) => {
                        R::Info(client.info(req(m, t)).await.map_err(status)?.into_inner())
                    }
                    shm_request::Op::Checkpoint(m) => R::Checkpoint(
                        client
                            .checkpoint(req(m, t))
                            .await
                            .map_err(status)?
                            .into_inner(),
                    ),
                    shm_request::Op::SetLimits(m) => R::SetLimits(
                        client
                            .set_limits(req(m, t))
                            .await
                            .map_err(status)?
                            .into_inner(),
                    ),
                    shm_request::Op::UpdatePriorities(m) => R::UpdatePriorities(
                        client
                            .update_priorities(req(m, t))
                            .await
                            .map_err(status)?
                            .into_inner(),
                    ),
                    _ => return Err(ClientError::BadResponse("not a unary operation".into())),
                })
            }),
        }
    }

    /// Per-table state of the service.
    pub fn info(&mut self, timeout: Duration) -> Result<InfoResponse, ClientError> {
        match self.unary(shm_request::Op::Info(InfoRequest {}), timeout)? {
            shm_response::Result::Info(r) => Ok(r),
            _ => Err(ClientError::BadResponse("expected an info response".into())),
        }
    }

    /// A snapshot now (returns once it is durable).
    pub fn checkpoint(&mut self, timeout: Duration) -> Result<CheckpointResponse, ClientError> {
        match self.unary(shm_request::Op::Checkpoint(CheckpointRequest {}), timeout)? {
            shm_response::Result::Checkpoint(r) => Ok(r),
            _ => Err(ClientError::BadResponse(
                "expected a checkpoint response".into(),
            )),
        }
    }

    /// Changes a table's rate limits (spi 0 = no ratio, only the minimum size).
    pub fn set_limits(
        &mut self,
        table: &str,
        min_size_to_sample: u64,
        samples_per_insert: f64,
        error_buffer: f64,
        timeout: Duration,
    ) -> Result<(), ClientError> {
        let op = shm_request::Op::SetLimits(SetLimitsRequest {
            table: table.into(),
            min_size_to_sample,
            samples_per_insert,
            error_buffer,
        });
        match self.unary(op, timeout)? {
            shm_response::Result::SetLimits(_) => Ok(()),
            _ => Err(ClientError::BadResponse(
                "expected a set-limits response".into(),
            )),
        }
    }

    /// Sets priorities of sampled keys (and, with `beta`, the table's importance-sampling
    /// exponent); returns how many keys were still held.
    pub fn update_priorities(
        &mut self,
        table: &str,
        keys: &[u64],
        priorities: &[f64],
        beta: Option<f64>,
        timeout: Duration,
    ) -> Result<u32, ClientError> {
        let op = shm_request::Op::UpdatePriorities(UpdatePrioritiesRequest {
            table: table.into(),
            keys: keys.to_vec(),
            priorities: priorities.to_vec(),
            beta: beta.unwrap_or(0.0),
        });
        match self.unary(op, timeout)? {
            shm_response::Result::UpdatePriorities(r) => Ok(r.updated),
            _ => Err(ClientError::BadResponse(
                "expected an update response".into(),
            )),
        }
    }
}

/// The client's shm settings: as the defaults, but spinning up to 250 µs for an answer before
/// sleeping. A replay call takes 50–200 µs to serve, and waking a sleeping vCPU costs 60–80 µs
/// on the machines measured, so a short spin halves small-call latency (`maxent bench replay`).
fn shm_options() -> ShmOptions {
    ShmOptions {
        spin: Duration::from_micros(250),
        ..ShmOptions::default()
    }
}
