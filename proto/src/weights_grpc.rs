//! The learner's gRPC face from the client side, for processes on other hosts or in other
//! containers: [`GrpcWeightSubscriber`] follows `PolicyService.StreamWeights` and hands out
//! the newest policy weights, with the same contract as the shared-memory
//! [`crate::weights::WeightSubscriber`]; [`LearnerClient`] asks `LearnerService.Info` and
//! `PolicyService.GetSpec`; [`PolicyClient`] asks `PolicyService.Act` for actions. All are
//! blocking and run their own tokio runtime.
//!
//! # Ordering and restarts
//!
//! Every [`PolicyWeights`](crate::v1::PolicyWeights) message carries the serving learner's *epoch* (wall-clock
//! nanoseconds when its server started) and the version. The subscriber orders weights by
//! `(epoch, version)`, as the shm subscriber does: within one learner versions rise; a
//! restarted learner has a later epoch, so its weights count as newer even if it numbers its
//! versions from the start again.
//!
//! # Reconnecting
//!
//! The subscriber's background thread keeps one stream open. When the learner goes away (the
//! stream fails or ends, or HTTP/2 keepalive pings go unanswered for [`KEEPALIVE`]) it
//! reconnects with exponential backoff from [`RECONNECT_MIN`] to [`RECONNECT_MAX`] and resumes
//! from the `(epoch, version)` it has, so the learner sends only what is newer.

use crate::serving::BearerToken;
use crate::v1::learner_service_client::LearnerServiceClient;
use crate::v1::policy_service_client::PolicyServiceClient;
use crate::v1::{
    space, ActRequest, ActResponse, BoxSpace, DiscreteSpace, GetSpecRequest, LearnerInfo,
    LearnerInfoRequest, PolicySpec, StreamWeightsRequest,
};
use maxent_core::space::Space;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use tonic::transport::{Channel, Endpoint};

/// The gRPC status codes the errors carry, for crates that do not depend on tonic.
pub use tonic::Code;

/// Largest gRPC message either side of the learner's services encodes or decodes (64 MiB).
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;
/// Largest weights blob that fits in one [`crate::v1::PolicyWeights`] message.
pub const MAX_WEIGHTS_BYTES: usize = MAX_MESSAGE_BYTES - 4096;
/// First wait before reconnecting after the learner went away; doubles up to [`RECONNECT_MAX`].
pub const RECONNECT_MIN: Duration = Duration::from_millis(100);
/// Longest wait between reconnection attempts.
pub const RECONNECT_MAX: Duration = Duration::from_secs(2);
/// HTTP/2 keepalive: a ping this often, and a connection whose ping is not answered within
/// this long counts as dead (both client and server use it).
pub const KEEPALIVE: Duration = Duration::from_secs(10);
/// Longest time to open a TCP connection.
pub const CONNECT_TIMEOUT: Duration = Duration::from_secs(2);

/// Why a call failed.
#[derive(Debug, thiserror::Error)]
pub enum GrpcError {
    /// The URL is not `http://HOST:PORT` (or `https://`, or `unix:PATH`).
    #[error("bad learner URL {0:?}: use http://HOST:PORT, https://HOST:PORT or unix:PATH")]
    BadUrl(String),
    /// The learner could not be reached (down, restarting) or the call timed out in transit.
    #[error("learner at {url} unreachable: {reason}")]
    Unavailable {
        /// The learner's URL.
        url: String,
        /// What the transport said.
        reason: String,
    },
    /// The learner answered with an error status.
    #[error("{code:?}: {message}")]
    Status {
        /// The gRPC status code.
        code: tonic::Code,
        /// The status message.
        message: String,
    },
    /// The answer could not be understood.
    #[error("malformed response: {0}")]
    BadResponse(String),
    /// The subscriber's background thread is gone (it panicked or could not start).
    #[error("weights stream of {url} stopped: {reason}")]
    Stopped {
        /// The learner's URL.
        url: String,
        /// Why.
        reason: String,
    },
}

impl GrpcError {
    /// The gRPC code of the failure (`Unavailable` for transport failures).
    pub fn code(&self) -> tonic::Code {
        match self {
            GrpcError::Status { code, .. } => *code,
            GrpcError::Unavailable { .. } => tonic::Code::Unavailable,
            GrpcError::BadUrl(_) => tonic::Code::InvalidArgument,
            GrpcError::BadResponse(_) | GrpcError::Stopped { .. } => tonic::Code::Internal,
        }
    }
}

/// A status as an error: transport failures (UNAVAILABLE, or the UNKNOWN "transport error" a
/// broken connection surfaces as) become [`GrpcError::Unavailable`].
pub(crate) fn status_error(url: &str, s: tonic::Status) -> GrpcError {
    match s.code() {
        tonic::Code::Unavailable => GrpcError::Unavailable {
            url: url.to_string(),
            reason: s.message().to_string(),
        },
        tonic::Code::Unknown if s.message().contains("transport error") => GrpcError::Unavailable {
            url: url.to_string(),
            reason: s.message().to_string(),
        },
        code => GrpcError::Status {
            code,
            message: s.message().to_string(),
        },
    }
}

/// Whether `url` names a gRPC server this module's clients can reach: `http://HOST:PORT`,
/// `https://HOST:PORT`, or `unix:PATH` with a path (a server's Unix socket, e.g. `maxent serve
/// --uds`).
pub fn is_grpc_url(url: &str) -> bool {
    url.starts_with("http://")
        || url.starts_with("https://")
        || url
            .strip_prefix("unix:")
            .is_some_and(|path| !path.is_empty() && path != "//")
}

/// The endpoint every client here uses: connect timeout, TCP_NODELAY, HTTP/2 keepalive; TLS
/// for https:// URLs, trusting the CA in MAXENT_TLS_CA when set, else the host's CA store;
/// a Unix socket for `unix:PATH`.
fn endpoint(url: &str) -> Result<Endpoint, GrpcError> {
    if !is_grpc_url(url) {
        return Err(GrpcError::BadUrl(url.to_string()));
    }
    let sec = crate::serving::ClientSecurity::from_env();
    Ok(crate::serving::endpoint(url, &sec)
        .map_err(|e| GrpcError::Unavailable {
            url: url.to_string(),
            reason: e.to_string(),
        })?
        .connect_timeout(CONNECT_TIMEOUT)
        .tcp_nodelay(true)
        .http2_keep_alive_interval(KEEPALIVE)
        .keep_alive_timeout(KEEPALIVE)
        .keep_alive_while_idle(true))
}

/// A channel to `url` that connects on first use, and the runtime that drives it (the
/// blocking clients' setup).
pub(crate) fn lazy_channel(url: &str) -> Result<(tokio::runtime::Runtime, Channel), GrpcError> {
    let ep = endpoint(url)?;
    let rt = runtime(url)?;
    let channel = {
        let _g = rt.enter();
        ep.connect_lazy()
    };
    Ok((rt, channel))
}

/// `GetSpec` through a blocking client's runtime.
fn get_spec(
    rt: &tokio::runtime::Runtime,
    url: &str,
    client: &mut Policy,
    timeout: Duration,
) -> Result<PolicySpec, GrpcError> {
    rt.block_on(unary(
        url,
        timeout,
        client.get_spec(request(GetSpecRequest {}, timeout)),
    ))
}

/// A PolicyService client that sends the bearer token of `MAXENT_AUTH_TOKEN` (`maxent
/// --auth-token`) on every call, when one is set.
type Policy =
    PolicyServiceClient<tonic::service::interceptor::InterceptedService<Channel, BearerToken>>;

fn policy_client(url: &str, channel: Channel) -> Result<Policy, GrpcError> {
    let bearer = crate::serving::ClientSecurity::from_env()
        .interceptor()
        .map_err(|e| GrpcError::Unavailable {
            url: url.to_string(),
            reason: e.to_string(),
        })?;
    Ok(PolicyServiceClient::with_interceptor(channel, bearer)
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES))
}

fn runtime(url: &str) -> Result<tokio::runtime::Runtime, GrpcError> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| GrpcError::Stopped {
            url: url.to_string(),
            reason: format!("cannot build a tokio runtime: {e}"),
        })
}

// ---------------------------------------------------------------------------------------------
// Spaces
// ---------------------------------------------------------------------------------------------

/// A `core` space as its wire message.
pub fn space_to_wire(s: &Space) -> crate::v1::Space {
    let kind = match s {
        Space::Box { low, high } => space::Kind::Box(BoxSpace {
            low: low.clone(),
            high: high.clone(),
        }),
        Space::Discrete { n } => space::Kind::Discrete(DiscreteSpace { n: *n as u32 }),
    };
    crate::v1::Space { kind: Some(kind) }
}

/// A wire space as a `core` space; an empty or inconsistent message is an error that says why.
pub fn space_from_wire(s: &crate::v1::Space) -> Result<Space, maxent_core::Invalid> {
    space_from_wire_problems(s).map_err(maxent_core::Invalid)
}

fn space_from_wire_problems(s: &crate::v1::Space) -> Result<Space, String> {
    match &s.kind {
        Some(space::Kind::Box(b)) => {
            if b.low.len() != b.high.len() {
                return Err(format!(
                    "box space with {} lower and {} upper bounds",
                    b.low.len(),
                    b.high.len()
                ));
            }
            if b.low
                .iter()
                .zip(&b.high)
                .any(|(l, h)| l.is_nan() || h.is_nan() || l > h)
            {
                return Err("box space with NaN or crossed bounds".into());
            }
            Ok(Space::Box {
                low: b.low.clone(),
                high: b.high.clone(),
            })
        }
        Some(space::Kind::Discrete(d)) if d.n > 0 => Ok(Space::Discrete { n: d.n as usize }),
        Some(space::Kind::Discrete(_)) => Err("discrete space with 0 actions".into()),
        None => Err("space without a kind".into()),
    }
}

/// The spec of a policy for `env_id` with these spaces (version 0: the server fills it in).
pub fn policy_spec(env_id: &str, observation: &Space, action: &Space) -> PolicySpec {
    PolicySpec {
        env_id: env_id.to_string(),
        observation_space: Some(space_to_wire(observation)),
        action_space: Some(space_to_wire(action)),
        policy_version: 0,
    }
}

// ---------------------------------------------------------------------------------------------
// Weight subscriber
// ---------------------------------------------------------------------------------------------

/// `(epoch, version)`: the order of weights across learner restarts.
type Key = (u64, u64);

#[derive(Default)]
struct Slot {
    /// The newest weights received and not yet returned.
    pending: Option<(Key, Vec<u8>)>,
    /// Whether a stream is open now.
    connected: bool,
    /// Why the last stream or connection attempt failed.
    last_error: Option<String>,
    /// Set when the background thread has ended unexpectedly.
    stopped: Option<String>,
}

struct Shared {
    slot: Mutex<Slot>,
    arrived: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Slot> {
        // A panic while holding the lock leaves plain data behind; keep using it.
        self.slot.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// An actor's end of the gRPC weight stream: fetches the newest weights. Cheap to poll with
/// [`GrpcWeightSubscriber::latest`]; a background thread keeps the stream to the learner open
/// and reconnects when it goes away.
pub struct GrpcWeightSubscriber {
    url: String,
    shared: Arc<Shared>,
    /// `(epoch, version)` of the last weights returned.
    last: Option<Key>,
    /// Dropping it stops the background thread.
    stop: Option<tokio::sync::watch::Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for GrpcWeightSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GrpcWeightSubscriber")
            .field("url", &self.url)
            .field("last", &self.last)
            .finish_non_exhaustive()
    }
}

impl GrpcWeightSubscriber {
    /// Follows the weights of the learner at `url` (`http://HOST:PORT`). Connecting is lazy:
    /// this succeeds while the learner is down, and weights arrive once it is up. Use
    /// [`GrpcWeightSubscriber::wait_newer`] to wait for them.
    pub fn connect(url: &str) -> Result<Self, GrpcError> {
        let ep = endpoint(url)?;
        let rt = runtime(url)?;
        let shared = Arc::new(Shared {
            slot: Mutex::new(Slot::default()),
            arrived: Condvar::new(),
        });
        let (stop_tx, stop_rx) = tokio::sync::watch::channel(());
        let thread = {
            let shared = Arc::clone(&shared);
            let owned = url.to_string();
            std::thread::Builder::new()
                .name("weights-grpc".into())
                .spawn(move || {
                    let guard = StoppedOnExit(Arc::clone(&shared));
                    rt.block_on(follow(&owned, ep, &shared, stop_rx));
                    std::mem::forget(guard);
                })
                .map_err(|e| GrpcError::Stopped {
                    url: url.to_string(),
                    reason: format!("cannot spawn the stream thread: {e}"),
                })?
        };
        Ok(Self {
            url: url.to_string(),
            shared,
            last: None,
            stop: Some(stop_tx),
            thread: Some(thread),
        })
    }

    /// The learner's URL.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// The version of the last weights returned, if any.
    pub fn last_version(&self) -> Option<u64> {
        self.last.map(|(_, v)| v)
    }

    /// Whether a stream to the learner is open now.
    pub fn is_connected(&self) -> bool {
        self.shared.lock().connected
    }

    /// Why the last stream or connection attempt failed, if one did.
    pub fn last_error(&self) -> Option<String> {
        self.shared.lock().last_error.clone()
    }

    /// Non-blocking: the newest weights not returned before, or `None`. Older versions that
    /// arrived meanwhile are skipped. An error only when the background thread is gone.
    pub fn latest(&mut self) -> Result<Option<(u64, Vec<u8>)>, GrpcError> {
        let mut slot = self.shared.lock();
        match slot.pending.take() {
            Some((key, bytes)) if self.last.is_none_or(|l| key > l) => {
                self.last = Some(key);
                Ok(Some((key.1, bytes)))
            }
            Some(_) => Ok(None),
            None => match &slot.stopped {
                Some(reason) => Err(GrpcError::Stopped {
                    url: self.url.clone(),
                    reason: reason.clone(),
                }),
                None => Ok(None),
            },
        }
    }

    /// Blocks until weights newer than the last ones returned arrive whose version exceeds
    /// `than` (or which come from a restarted learner, see the module docs), or until
    /// `timeout` passes (`Ok(None)`).
    pub fn wait_newer(
        &mut self,
        than: u64,
        timeout: Duration,
    ) -> Result<Option<(u64, Vec<u8>)>, GrpcError> {
        let deadline = Instant::now() + timeout;
        let epoch_before = self.last.map(|(e, _)| e);
        loop {
            if let Some((version, bytes)) = self.latest()? {
                let new_epoch = self.last.map(|(e, _)| e) != epoch_before && epoch_before.is_some();
                if version > than || new_epoch {
                    return Ok(Some((version, bytes)));
                }
                continue;
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            let slot = self.shared.lock();
            if slot.pending.is_none() && slot.stopped.is_none() {
                let _unused = self
                    .shared
                    .arrived
                    .wait_timeout(slot, deadline - now)
                    .unwrap_or_else(|e| e.into_inner());
            }
        }
    }
}

impl Drop for GrpcWeightSubscriber {
    fn drop(&mut self) {
        self.stop.take();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Marks the subscriber stopped if the background thread unwinds.
struct StoppedOnExit(Arc<Shared>);

impl Drop for StoppedOnExit {
    fn drop(&mut self) {
        let mut slot = self.0.lock();
        slot.connected = false;
        slot.stopped = Some("the stream thread panicked".into());
        drop(slot);
        self.0.arrived.notify_all();
    }
}

/// The background loop: one stream at a time, reconnecting with backoff, until `stop`'s
/// sender is dropped.
async fn follow(
    url: &str,
    ep: Endpoint,
    shared: &Shared,
    mut stop: tokio::sync::watch::Receiver<()>,
) {
    let mut have: Option<Key> = None;
    let mut backoff = RECONNECT_MIN;
    loop {
        let reason = tokio::select! {
            r = stream_once(&ep, shared, &mut have, &mut backoff) => r,
            _ = stop.changed() => return,
        };
        {
            let mut slot = shared.lock();
            slot.connected = false;
            slot.last_error = Some(reason.clone());
        }
        tracing::debug!(url, reason, ?backoff, "weights stream lost; reconnecting");
        tokio::select! {
            _ = tokio::time::sleep(backoff) => {}
            _ = stop.changed() => return,
        }
        backoff = (backoff * 2).min(RECONNECT_MAX);
    }
}

/// Opens one stream and follows it until it fails; returns why it ended.
async fn stream_once(
    ep: &Endpoint,
    shared: &Shared,
    have: &mut Option<Key>,
    backoff: &mut Duration,
) -> String {
    let channel = match ep.connect().await {
        Ok(c) => c,
        Err(e) => return format!("connect: {e}"),
    };
    let mut client = match policy_client(&ep.uri().to_string(), channel) {
        Ok(c) => c,
        Err(e) => return e.to_string(),
    };
    let (from_epoch, from_version) = have.unwrap_or((0, 0));
    let req = StreamWeightsRequest {
        from_version,
        from_epoch,
    };
    let mut stream = match client.stream_weights(req).await {
        Ok(r) => r.into_inner(),
        Err(s) => return format!("StreamWeights: {}", s.message()),
    };
    {
        let mut slot = shared.lock();
        slot.connected = true;
        slot.last_error = None;
    }
    *backoff = RECONNECT_MIN;
    loop {
        match stream.message().await {
            Ok(Some(w)) => {
                let key = (w.epoch, w.version);
                if have.is_some_and(|h| key <= h) {
                    continue;
                }
                *have = Some(key);
                let bytes = Vec::from(w.safetensors);
                shared.lock().pending = Some((key, bytes));
                shared.arrived.notify_all();
            }
            Ok(None) => return "the learner ended the stream".into(),
            Err(s) => return format!("stream: {}", s.message()),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Learner client
// ---------------------------------------------------------------------------------------------

/// A blocking client of the learner's `LearnerService` and `PolicyService` unary calls.
pub struct LearnerClient {
    url: String,
    rt: tokio::runtime::Runtime,
    learner: LearnerServiceClient<Channel>,
    policy: Policy,
}

impl std::fmt::Debug for LearnerClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LearnerClient")
            .field("url", &self.url)
            .finish_non_exhaustive()
    }
}

impl LearnerClient {
    /// A client for the learner at `url` (`http://HOST:PORT`). Connecting is lazy: this
    /// succeeds while the learner is down, and calls fail with `Unavailable` until it is up.
    pub fn connect(url: &str) -> Result<Self, GrpcError> {
        let (rt, channel) = lazy_channel(url)?;
        Ok(Self {
            url: url.to_string(),
            rt,
            learner: LearnerServiceClient::new(channel.clone()),
            policy: policy_client(url, channel)?,
        })
    }

    /// The learner's URL.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// What the learner is doing.
    pub fn info(&mut self, timeout: Duration) -> Result<LearnerInfo, GrpcError> {
        let url = &self.url;
        let client = &mut self.learner;
        self.rt.block_on(unary(
            url,
            timeout,
            client.info(request(LearnerInfoRequest {}, timeout)),
        ))
    }

    /// The policy's environment, spaces and current version.
    pub fn spec(&mut self, timeout: Duration) -> Result<PolicySpec, GrpcError> {
        get_spec(&self.rt, &self.url, &mut self.policy, timeout)
    }
}

// ---------------------------------------------------------------------------------------------
// Policy client
// ---------------------------------------------------------------------------------------------

/// A blocking client of `PolicyService`'s unary calls (`Act`, `GetSpec`), for clients that ask
/// a learner or `maxent serve` for actions. One connection, its own tokio runtime.
pub struct PolicyClient {
    url: String,
    rt: tokio::runtime::Runtime,
    policy: Policy,
}

impl std::fmt::Debug for PolicyClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PolicyClient")
            .field("url", &self.url)
            .finish_non_exhaustive()
    }
}

impl PolicyClient {
    /// A client for the policy server at `url` (`http://HOST:PORT`). Connecting is lazy: this
    /// succeeds while the server is down, and calls fail with `Unavailable` until it is up.
    pub fn connect(url: &str) -> Result<Self, GrpcError> {
        let (rt, channel) = lazy_channel(url)?;
        Ok(Self {
            url: url.to_string(),
            rt,
            policy: policy_client(url, channel)?,
        })
    }

    /// The server's URL.
    pub fn url(&self) -> &str {
        &self.url
    }

    /// Actions for `batch_size` observation rows `observations` (row-major): the policy's mode
    /// when `deterministic`, else a sample. A bad request is a [`GrpcError::Status`] with code
    /// `InvalidArgument` and the server's message.
    pub fn act(
        &mut self,
        observations: &[f32],
        batch_size: u32,
        deterministic: bool,
        timeout: Duration,
    ) -> Result<ActResponse, GrpcError> {
        let req = ActRequest {
            observations: observations.to_vec(),
            batch_size,
            deterministic,
        };
        let url = &self.url;
        let client = &mut self.policy;
        self.rt
            .block_on(unary(url, timeout, client.act(request(req, timeout))))
    }

    /// The policy's environment, spaces and current version.
    pub fn spec(&mut self, timeout: Duration) -> Result<PolicySpec, GrpcError> {
        get_spec(&self.rt, &self.url, &mut self.policy, timeout)
    }
}

pub(crate) fn request<T>(m: T, timeout: Duration) -> tonic::Request<T> {
    let mut r = tonic::Request::new(m);
    r.set_timeout(timeout);
    r
}

/// Runs one call with a hard `timeout` (the deadline header alone does not bound connecting).
pub(crate) async fn unary<T>(
    url: &str,
    timeout: Duration,
    call: impl std::future::Future<Output = Result<tonic::Response<T>, tonic::Status>>,
) -> Result<T, GrpcError> {
    match tokio::time::timeout(timeout, call).await {
        Ok(Ok(r)) => Ok(r.into_inner()),
        Ok(Err(s)) => Err(status_error(url, s)),
        Err(_) => Err(GrpcError::Unavailable {
            url: url.to_string(),
            reason: format!("no answer within {timeout:?}"),
        }),
    }
}
