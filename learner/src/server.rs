//! The learner's gRPC server: `PolicyService` (the policy's spec, and its weights streamed to
//! actors on other hosts) and `LearnerService` (what the learner is doing, for `maxent status`).
//!
//! The SAC loop is synchronous, so the server runs on a tokio runtime of its own, on one
//! thread. The loop talks to it through a [`LearnerHandle`]: [`LearnerHandle::publish`] puts
//! new weights into a `tokio::sync::watch` channel (latest-value: each stream sends the newest
//! version when its client can take it, skipping versions a slow client had no time for, and
//! nothing queues up), [`LearnerHandle::update_info`] changes what `Info` reports.
//!
//! # Shutdown
//!
//! [`LearnerHandle::shutdown`], or dropping the last handle, ends every weight stream, stops
//! accepting connections and waits for the server thread (at most [`SHUTDOWN_GRACE`] for
//! connections to drain), so the port is free when it returns.

use crate::inference::{Engine, InferenceConfig, InferenceStats, Reply};
use maxent_proto::serving::{self, Security};
use maxent_proto::v1::learner_service_server::{LearnerService, LearnerServiceServer};
use maxent_proto::v1::policy_service_server::{PolicyService, PolicyServiceServer};
use maxent_proto::v1::{
    ActRequest, ActResponse, ActStreamRequest, ActStreamResponse, GetSpecRequest, LearnerInfo,
    LearnerInfoRequest, PolicySpec, PolicyWeights, StreamWeightsRequest,
};
use maxent_proto::weights_grpc::{KEEPALIVE, MAX_MESSAGE_BYTES, MAX_WEIGHTS_BYTES};
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use tokio::sync::watch;
use tokio_stream::wrappers::WatchStream;
use tokio_stream::{Stream, StreamExt};
use tonic::codegen::Bytes;
use tonic::{Request, Response, Status};

/// How long shutdown waits for open connections to drain before closing them. Short: weight
/// streams end at once, unary calls take microseconds, and an idle connection of a blocking
/// client (whose runtime runs only during its calls) never answers HTTP/2's graceful-shutdown
/// ping, so it is closed when this passes.
pub const SHUTDOWN_GRACE: Duration = Duration::from_millis(500);

/// The values of [`LearnerInfo::state`], and their names as people read them.
pub mod state {
    pub use maxent_proto::v1::LearnerState;
    /// The server is up; training has not begun.
    pub const STARTING: LearnerState = LearnerState::Starting;
    /// The replay service has too little data (or is away).
    pub const WAITING_FOR_DATA: LearnerState = LearnerState::WaitingForData;
    /// Inverse RL: no reward network has arrived from the reward learner yet.
    pub const WAITING_FOR_REWARD: LearnerState = LearnerState::WaitingForReward;
    /// SAC updates are running.
    pub const TRAINING: LearnerState = LearnerState::Training;
    /// The deterministic policy is being evaluated.
    pub const EVALUATING: LearnerState = LearnerState::Evaluating;
    /// Training has ended.
    pub const DONE: LearnerState = LearnerState::Done;
    /// A trained policy is served (`maxent serve`).
    pub const SERVING: LearnerState = LearnerState::Serving;

    /// "waiting for data", "training", …: the state as a progress line shows it.
    pub fn name(s: LearnerState) -> &'static str {
        match s {
            LearnerState::Unspecified => "unknown",
            LearnerState::Starting => "starting",
            LearnerState::WaitingForData => "waiting for data",
            LearnerState::WaitingForReward => "waiting for reward",
            LearnerState::Training => "training",
            LearnerState::Evaluating => "evaluating",
            LearnerState::Done => "done",
            LearnerState::Serving => "serving",
        }
    }

    /// [`name`] of an info's state field.
    pub fn name_of(info: &maxent_proto::v1::LearnerInfo) -> &'static str {
        name(info.state())
    }
}

/// How a [`LearnerServer`] is set up beyond its address and spec.
#[derive(Clone, Debug, Default)]
pub struct ServerOptions {
    /// `Act`'s batching.
    pub inference: InferenceConfig,
    /// TLS for the server (see `maxent_proto::serving`).
    pub security: Security,
    /// Threads of the server's tokio runtime; 0 or 1 (the default): one thread, which leaves
    /// the other cores to the SAC loop. A server that does nothing else (`maxent serve`) can
    /// handle more calls with more.
    pub threads: usize,
    /// The blobs published are not a policy (the reward learner streams its reward network
    /// this way): `Act` fails with FAILED_PRECONDITION and this message, and publishing does
    /// not hand the blobs to the batching engine.
    pub no_act: Option<String>,
    /// Also serve on this Unix domain socket (clients connect to `unix:PATH`), beside the TCP
    /// address: the same services, the same token, but no TLS (the socket file's permissions,
    /// owner and group only, guard it). Local clients skip TCP's loopback stack: fewer CPU
    /// cycles per call in the kernel. A stale socket file (nothing listening) is replaced; a
    /// live one, or any other file, is refused. The file is removed at shutdown.
    pub uds: Option<std::path::PathBuf>,
}

/// The security flags of a learner-side gRPC server (`maxent learner`, `maxent reward`,
/// `maxent serve`): the same flags and files as `maxent replay`'s.
#[derive(clap::Args, Clone, Debug, Default, serde::Serialize)]
pub struct SecurityFlags {
    /// File holding a bearer token that every PolicyService call (GetSpec, StreamWeights, Act)
    /// must carry (`authorization: Bearer <token>`); LearnerService.Info, health and reflection
    /// stay open. Unset: the token of `maxent --auth-token` (the environment variable
    /// MAXENT_AUTH_TOKEN), if any.
    #[arg(long)]
    pub auth_token_file: Option<std::path::PathBuf>,
    /// PEM certificate chain: serve gRPC over TLS (needs --tls-key).
    #[arg(long, requires = "tls_key", env = "MAXENT_TLS_CERT")]
    pub tls_cert: Option<std::path::PathBuf>,
    /// PEM private key of --tls-cert.
    #[arg(long, requires = "tls_cert", env = "MAXENT_TLS_KEY")]
    pub tls_key: Option<std::path::PathBuf>,
    /// Serve beyond loopback without a token (refused otherwise): only on a network that
    /// something else guards.
    #[arg(long)]
    pub insecure: bool,
}

impl SecurityFlags {
    /// The server's [`Security`]: files read and checked now, so a bad path fails at start.
    pub fn security(&self) -> Result<Security, serving::SecurityError> {
        Ok(Security {
            insecure: self.insecure,
            ..Security::from_flags(
                self.auth_token_file.as_deref(),
                self.tls_cert.as_deref(),
                self.tls_key.as_deref(),
            )?
        })
    }
}

/// What can go wrong starting the server or publishing.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// The Unix socket of [`ServerOptions::uds`] could not be bound.
    #[error("learner server on unix:{}: {reason}", path.display())]
    Uds {
        /// The socket path asked for.
        path: std::path::PathBuf,
        /// Why.
        reason: String,
    },
    /// Binding the address or building the runtime failed.
    #[error("learner server on {addr}: {source}")]
    Io {
        /// The address asked for.
        addr: SocketAddr,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The TLS settings could not be applied.
    #[error("learner server on {addr}: {reason}")]
    Security {
        /// The address asked for.
        addr: SocketAddr,
        /// What was wrong.
        reason: String,
    },
    /// `publish` was called with a version not above the previous one.
    #[error("weights version {version} does not increase on {last}")]
    VersionNotIncreasing {
        /// The version given.
        version: u64,
        /// The last version published.
        last: u64,
    },
    /// The weights do not fit in one gRPC message.
    #[error("weights blob of {len} bytes exceeds the limit of {max} bytes")]
    TooLarge {
        /// Length of the blob.
        len: usize,
        /// The limit.
        max: usize,
    },
}

/// What the weight streams watch: the latest weights, and whether the server is closing.
#[derive(Clone, Debug, Default)]
struct Published {
    latest: Option<PolicyWeights>,
    closed: bool,
}

/// State shared by the handles and the services.
struct State {
    /// Wall-clock nanoseconds when the server started; tags every weights message.
    epoch: u64,
    started: Instant,
    spec: PolicySpec,
    info: Mutex<LearnerInfo>,
    weights: watch::Sender<Published>,
    /// Answers `Act` from the latest published policy.
    engine: Engine,
    /// [`ServerOptions::no_act`].
    no_act: Option<String>,
    /// The token PolicyService calls must carry, if any.
    security: Security,
}

impl State {
    fn info(&self) -> MutexGuard<'_, LearnerInfo> {
        self.info.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn version(&self) -> u64 {
        self.weights
            .borrow()
            .latest
            .as_ref()
            .map_or(0, |w| w.version)
    }

    fn close(&self) {
        self.weights.send_modify(|p| p.closed = true);
    }
}

/// The learner's gRPC server. See the module docs.
pub struct LearnerServer;

impl LearnerServer {
    /// [`LearnerServer::start_with`] for a training process: `Info` starts with the spec's env,
    /// the update target and the updates already done (a resumed process), in state "waiting
    /// for data".
    pub fn start_training(
        addr: SocketAddr,
        spec: PolicySpec,
        opts: ServerOptions,
        target_updates: u64,
        updates: u64,
    ) -> Result<LearnerHandle, ServerError> {
        let env = spec.env_id.clone();
        let h = Self::start_with(addr, spec, opts)?;
        h.update_info(|i| {
            i.env = env;
            i.target_updates = target_updates;
            i.updates = updates;
        });
        h.set_state(state::WAITING_FOR_DATA);
        Ok(h)
    }

    /// Binds `addr` (port 0 picks a free port, see [`LearnerHandle::local_addr`]) and serves
    /// `PolicyService` and `LearnerService` on a thread of its own until the last handle is
    /// dropped or [`LearnerHandle::shutdown`] is called. `spec.policy_version` is ignored: the
    /// server reports the latest published version.
    pub fn start(addr: SocketAddr, spec: PolicySpec) -> Result<LearnerHandle, ServerError> {
        Self::start_with(addr, spec, ServerOptions::default())
    }

    /// [`LearnerServer::start`] with `Act`'s batching and the server's security configured:
    /// TLS, and a token that every PolicyService call must carry (UNAUTHENTICATED otherwise;
    /// weights and actions are what a deployment protects). LearnerService.Info, health and
    /// reflection answer without one, as replay's Info does.
    pub fn start_with(
        addr: SocketAddr,
        spec: PolicySpec,
        opts: ServerOptions,
    ) -> Result<LearnerHandle, ServerError> {
        let builder = serving::builder(&opts.security).map_err(|e| ServerError::Security {
            addr,
            reason: e.to_string(),
        })?;
        let io = |source| ServerError::Io { addr, source };
        serving::check_exposure(addr, &opts.security).map_err(|e| {
            io(std::io::Error::new(
                std::io::ErrorKind::PermissionDenied,
                e.to_string(),
            ))
        })?;
        let std_listener = std::net::TcpListener::bind(addr).map_err(io)?;
        std_listener.set_nonblocking(true).map_err(io)?;
        let local = std_listener.local_addr().map_err(io)?;
        let rt = match opts.threads {
            0 | 1 => tokio::runtime::Builder::new_current_thread(),
            n => {
                let mut b = tokio::runtime::Builder::new_multi_thread();
                b.worker_threads(n);
                b
            }
        }
        // Named apart from other runtimes' `tokio-rt-worker`s (a client's in the same process,
        // as in `maxent bench act`), for `top -H` and profiles.
        .thread_name("policy-grpc")
        .enable_all()
        .build()
        .map_err(io)?;
        let listener = {
            let _g = rt.enter();
            tokio::net::TcpListener::from_std(std_listener).map_err(io)?
        };
        let (uds, uds_listener) = match &opts.uds {
            Some(path) => {
                let uds_err = |reason| ServerError::Uds {
                    path: path.clone(),
                    reason,
                };
                let _g = rt.enter();
                let (bound, l) = serving::UnixSocket::bind(path).map_err(uds_err)?;
                (Some(bound), Some(l))
            }
            None => (None, None),
        };
        // TCP_NODELAY: small answers otherwise wait for delayed ACKs.
        let incoming =
            tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true));
        let epoch = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(1)
            .max(1);
        let info = LearnerInfo {
            env: spec.env_id.clone(),
            state: state::STARTING as i32,
            pid: std::process::id(),
            ..LearnerInfo::default()
        };
        let (weights, _) = watch::channel(Published::default());
        let engine = Engine::start(opts.inference.clone()).map_err(io)?;
        let shared = Arc::new(State {
            epoch,
            started: Instant::now(),
            spec,
            info: Mutex::new(info),
            weights,
            engine,
            no_act: opts.no_act.clone(),
            security: opts.security.clone(),
        });
        let thread = {
            let shared = Arc::clone(&shared);
            std::thread::Builder::new()
                .name("learner-grpc".into())
                .spawn(move || {
                    rt.block_on(serve(shared, builder, incoming, uds_listener, local));
                    rt.shutdown_timeout(Duration::from_millis(200));
                })
                .map_err(io)?
        };
        tracing::info!(addr = %local, "learner gRPC listening");
        if let Some(b) = &uds {
            tracing::info!(path = %b.path().display(), "learner gRPC listening on a Unix socket too");
        }
        Ok(LearnerHandle {
            inner: Arc::new(Inner {
                addr: local,
                uds,
                state: shared,
                thread: Mutex::new(Some(thread)),
            }),
        })
    }
}

/// Serves until the state is closed, then drains for at most [`SHUTDOWN_GRACE`]: on the TCP
/// listener, and on the Unix socket where there is one (the same services, without TLS).
async fn serve(
    shared: Arc<State>,
    builder: tonic::transport::Server,
    incoming: tonic::transport::server::TcpIncoming,
    uds: Option<tokio::net::UnixListener>,
    addr: SocketAddr,
) {
    let mut closed = shared.weights.subscribe();
    let mut closed_uds = shared.weights.subscribe();
    let mut closed_too = shared.weights.subscribe();
    // The token is checked on the headers before a body is decoded, and again inside each
    // handler; LearnerService.Info stays open.
    let policy = PolicyServiceServer::new(PolicyGrpc(Arc::clone(&shared)))
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let policy = serving::authenticated(policy, &shared.security, &[]);
    let learner = serving::authenticated(
        LearnerServiceServer::new(LearnerGrpc(Arc::clone(&shared))),
        &shared.security,
        &["Info"],
    );
    drop(shared);
    // grpc.health.v1 ("" and both services SERVING) and server reflection, for generic tools.
    let (_health_reporter, health) =
        serving::health(&["maxent.v1.PolicyService", "maxent.v1.LearnerService"]).await;
    let routes = |b: tonic::transport::Server| {
        b.http2_keepalive_interval(Some(KEEPALIVE))
            .http2_keepalive_timeout(Some(KEEPALIVE))
            .add_service(health.clone())
            .add_service(serving::reflection())
            .add_service(serving::reflection_v1alpha())
            .add_service(policy.clone())
            .add_service(learner.clone())
    };
    let tcp = routes(builder).serve_with_incoming_shutdown(incoming, async move {
        let _ = closed.wait_for(|p| p.closed).await;
    });
    let unix = serving::serve_unix(uds, routes, async move {
        let _ = closed_uds.wait_for(|p| p.closed).await;
    });
    let server = async { tokio::join!(tcp, unix) };
    tokio::pin!(server);
    tokio::select! {
        (tcp, unix) = &mut server => {
            if let Err(e) = tcp {
                tracing::error!(%addr, "learner gRPC server failed: {e}");
            }
            if let Err(e) = unix {
                tracing::error!(%addr, "learner gRPC server on the Unix socket failed: {e}");
            }
        }
        _ = async {
            let _ = closed_too.wait_for(|p| p.closed).await;
            tokio::time::sleep(SHUTDOWN_GRACE).await;
        } => tracing::warn!(%addr, "learner gRPC connections did not drain; closing them"),
    }
    tracing::info!(%addr, "learner gRPC stopped");
}

struct Inner {
    addr: SocketAddr,
    uds: Option<serving::UnixSocket>,
    state: Arc<State>,
    thread: Mutex<Option<JoinHandle<()>>>,
}

impl Inner {
    fn shutdown(&self) {
        self.state.close();
        let thread = self.thread.lock().unwrap_or_else(|e| e.into_inner()).take();
        if let Some(t) = thread {
            let _ = t.join();
        }
        if let Some(b) = &self.uds {
            b.remove_file();
        }
        self.state.engine.shutdown();
    }
}

impl Drop for Inner {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The learner loop's end of the server: cheap to clone and to call from any thread.
#[derive(Clone)]
pub struct LearnerHandle {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for LearnerHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LearnerHandle")
            .field("addr", &self.inner.addr)
            .field("epoch", &self.inner.state.epoch)
            .field("policy_version", &self.inner.state.version())
            .finish_non_exhaustive()
    }
}

impl LearnerHandle {
    /// The address the server is bound to (the real port when started on port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.inner.addr
    }

    /// `http://ADDR` of the server, for clients.
    pub fn url(&self) -> String {
        format!("http://{}", self.inner.addr)
    }

    /// `unix:PATH` of the server's Unix socket ([`ServerOptions::uds`]), if it has one: the
    /// target tonic's and gRPC C-core's clients (Python's `grpcio`) both take.
    pub fn uds_url(&self) -> Option<String> {
        self.inner.uds.as_ref().map(serving::UnixSocket::url)
    }

    /// This server's epoch (wall-clock nanoseconds at start), carried by every weights message.
    pub fn epoch(&self) -> u64 {
        self.inner.state.epoch
    }

    /// The latest published version (0 = none yet).
    pub fn policy_version(&self) -> u64 {
        self.inner.state.version()
    }

    /// Makes `bytes` (a safetensors file) the current policy as `version`, which must exceed
    /// the previous one, and wakes every weight stream. Cheap: no copy, never blocks on clients.
    pub fn publish(&self, version: u64, bytes: Vec<u8>) -> Result<(), ServerError> {
        if bytes.len() > MAX_WEIGHTS_BYTES {
            return Err(ServerError::TooLarge {
                len: bytes.len(),
                max: MAX_WEIGHTS_BYTES,
            });
        }
        let epoch = self.inner.state.epoch;
        let bytes = Bytes::from(bytes);
        let mut result = Ok(());
        self.inner.state.weights.send_if_modified(|p| {
            if let Some(last) = p.latest.as_ref().map(|w| w.version) {
                if version <= last {
                    result = Err(ServerError::VersionNotIncreasing { version, last });
                    return false;
                }
            }
            p.latest = Some(PolicyWeights {
                version,
                safetensors: bytes.clone(),
                epoch,
            });
            true
        });
        if result.is_ok() {
            self.inner.state.info().policy_version = version;
            if self.inner.state.no_act.is_some() {
                return result;
            }
            if let Err(e) = self.inner.state.engine.publish(version, bytes) {
                tracing::warn!(version, "weights published, but Act cannot use them: {e}");
            }
        }
        result
    }

    /// What `Act`'s batching engine has done so far.
    pub fn inference_stats(&self) -> InferenceStats {
        self.inner.state.engine.stats()
    }

    /// Changes what `Info` reports. `pid`, `uptime_s` and `policy_version` are filled in by
    /// the server at each call, whatever `f` sets them to.
    pub fn update_info(&self, f: impl FnOnce(&mut LearnerInfo)) {
        f(&mut self.inner.state.info());
    }

    /// Sets [`LearnerInfo::state`] (see [`state`]).
    pub fn set_state(&self, s: state::LearnerState) {
        self.update_info(|i| i.set_state(s));
    }

    /// What `Info` would answer now.
    pub fn info(&self) -> LearnerInfo {
        info_now(&self.inner.state)
    }

    /// Ends every weight stream, stops the server and waits for its thread, so the port is
    /// free on return. Every clone of this handle is affected; later publishes are kept but
    /// go nowhere. Dropping the last handle does the same.
    pub fn shutdown(&self) {
        self.inner.shutdown();
    }
}

fn info_now(state: &State) -> LearnerInfo {
    let mut info = state.info().clone();
    info.pid = std::process::id();
    info.uptime_s = state.started.elapsed().as_secs_f64();
    info.policy_version = state.version();
    info
}

// ---------------------------------------------------------------------------------------------
// Services
// ---------------------------------------------------------------------------------------------

struct PolicyGrpc(Arc<State>);

type WeightStream = Pin<Box<dyn Stream<Item = Result<PolicyWeights, Status>> + Send>>;
type ActAnswers = Pin<Box<dyn Stream<Item = Result<ActStreamResponse, Status>> + Send>>;

/// Requests one `ActStream` may have in flight at once; past it the server reads no more of
/// that stream's requests until answers have gone out (HTTP/2 flow control then holds the
/// client back).
pub const ACT_STREAM_IN_FLIGHT: usize = 1024;

/// One stream request's answer: the response, or Act's status for it in `code`/`message`.
fn stream_answer(id: u64, r: Result<ActResponse, Status>) -> ActStreamResponse {
    match r {
        Ok(response) => ActStreamResponse {
            id,
            response: Some(response),
            code: 0,
            message: String::new(),
        },
        Err(s) => ActStreamResponse {
            id,
            response: None,
            code: s.code() as u32,
            message: s.message().to_string(),
        },
    }
}

#[tonic::async_trait]
impl PolicyService for PolicyGrpc {
    type StreamWeightsStream = WeightStream;
    type ActStreamStream = ActAnswers;

    async fn act_stream(
        &self,
        req: Request<tonic::Streaming<ActStreamRequest>>,
    ) -> Result<Response<ActAnswers>, Status> {
        self.0.security.check(&req)?;
        if let Some(why) = &self.0.no_act {
            return Err(Status::failed_precondition(why.clone()));
        }
        let mut inbound = req.into_inner();
        let state = Arc::clone(&self.0);
        // Each answer goes into the channel with its request's slot, which is freed once the
        // answer is taken to be sent: requests in flight plus answers waiting to go out never
        // exceed the channel's capacity, so the inference thread's `try_send` never finds it
        // full (it fails only once the client has gone).
        let (tx, rx) = tokio::sync::mpsc::channel(ACT_STREAM_IN_FLIGHT);
        let slots = Arc::new(tokio::sync::Semaphore::new(ACT_STREAM_IN_FLIGHT));
        let mut closed = self.0.weights.subscribe();
        tokio::spawn(async move {
            loop {
                // A slot first: at most ACT_STREAM_IN_FLIGHT requests of this stream in flight.
                let Ok(slot) = Arc::clone(&slots).acquire_owned().await else {
                    return;
                };
                let m = tokio::select! {
                    m = inbound.next() => match m {
                        Some(Ok(m)) => m,
                        // The client closed its side (the answers in flight still go out) or
                        // the connection broke.
                        Some(Err(_)) | None => return,
                    },
                    // The server is shutting down: end the stream (after what is in flight).
                    _ = closed.wait_for(|p| p.closed) => return,
                };
                let (tx, id) = (tx.clone(), m.id);
                let reply: Reply = Box::new(move |r| {
                    let _ = tx.try_send((stream_answer(id, r), slot));
                });
                // Each request joins the engine's queue on its own, so one stream's requests
                // in flight batch with each other and with every other caller's; the engine
                // answers it straight into this stream.
                match m.request {
                    Some(r) => state.engine.submit(r, reply),
                    None => reply(Err(Status::invalid_argument(
                        "an ActStreamRequest without its request",
                    ))),
                }
            }
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(rx).map(|(answer, _slot)| Ok(answer)),
        )))
    }

    async fn act(&self, req: Request<ActRequest>) -> Result<Response<ActResponse>, Status> {
        self.0.security.check(&req)?;
        if let Some(why) = &self.0.no_act {
            return Err(Status::failed_precondition(why.clone()));
        }
        self.0.engine.act(req.into_inner()).await.map(Response::new)
    }

    async fn get_spec(&self, req: Request<GetSpecRequest>) -> Result<Response<PolicySpec>, Status> {
        self.0.security.check(&req)?;
        let mut spec = self.0.spec.clone();
        spec.policy_version = self.0.version();
        Ok(Response::new(spec))
    }

    async fn stream_weights(
        &self,
        req: Request<StreamWeightsRequest>,
    ) -> Result<Response<Self::StreamWeightsStream>, Status> {
        self.0.security.check(&req)?;
        let r = req.into_inner();
        // The newest version the client has of *this* server's weights, if any: an epoch of 0
        // means "this server's" (from_version 0 then means none); another epoch means the
        // client's versions belong to an earlier learner and say nothing about this one's.
        let same_server = r.from_epoch == self.0.epoch || (r.from_epoch == 0 && r.from_version > 0);
        let mut floor = same_server.then_some(r.from_version);
        // WatchStream yields the current value first, then the newest value after each change
        // (whatever changed in between while the client was slow is skipped).
        let stream = WatchStream::new(self.0.weights.subscribe())
            .take_while(|p| !p.closed)
            .filter_map(move |p| {
                let w = p.latest?;
                if floor.is_some_and(|f| w.version <= f) {
                    return None;
                }
                floor = Some(w.version);
                Some(Ok(w))
            });
        Ok(Response::new(Box::pin(stream)))
    }
}

struct LearnerGrpc(Arc<State>);

#[tonic::async_trait]
impl LearnerService for LearnerGrpc {
    async fn info(&self, _: Request<LearnerInfoRequest>) -> Result<Response<LearnerInfo>, Status> {
        Ok(Response::new(info_now(&self.0)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A current-thread runtime and a channel to `h`, connected.
    fn connect(h: &LearnerHandle) -> (tokio::runtime::Runtime, tonic::transport::Channel) {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let ch = rt
            .block_on(
                tonic::transport::Endpoint::from_shared(h.url())
                    .unwrap()
                    .connect(),
            )
            .unwrap();
        (rt, ch)
    }

    #[test]
    fn handle_is_send_and_sync() {
        fn send_sync<T: Send + Sync + Clone>() {}
        send_sync::<LearnerHandle>();
    }

    /// The server answers the standard health check for its services, and Act before the
    /// first publish says there is no policy yet.
    #[test]
    fn health_is_served_and_act_waits_for_a_policy() {
        use maxent_proto::serving::health_pb;
        use maxent_proto::v1::policy_service_client::PolicyServiceClient;
        let h = LearnerServer::start("127.0.0.1:0".parse().unwrap(), PolicySpec::default())
            .expect("start");
        let (rt, ch) = connect(&h);
        rt.block_on(async {
            let mut c = health_pb::health_client::HealthClient::new(ch.clone());
            for service in ["", "maxent.v1.PolicyService", "maxent.v1.LearnerService"] {
                let r = c
                    .check(health_pb::HealthCheckRequest {
                        service: service.into(),
                    })
                    .await
                    .unwrap()
                    .into_inner();
                assert_eq!(
                    r.status,
                    health_pb::health_check_response::ServingStatus::Serving as i32
                );
            }
            let e = PolicyServiceClient::new(ch)
                .act(ActRequest {
                    observations: vec![0.0; 3],
                    batch_size: 1,
                    deterministic: true,
                })
                .await
                .unwrap_err();
            assert_eq!(e.code(), tonic::Code::FailedPrecondition);
            assert!(e.message().contains("no policy"), "{}", e.message());
        });
        h.shutdown();
    }

    /// With `uds`, the same services answer on the socket too (a deterministic Act gives the
    /// TCP answer bit for bit), and the file is the owner's and group's only. A second server
    /// on the live socket is refused without touching it; a stale socket file is replaced;
    /// any other file is refused and left as it was; shutdown removes the socket file.
    #[test]
    fn a_unix_socket_serves_the_same_calls_and_its_file_is_guarded() {
        use maxent_proto::v1::policy_service_client::PolicyServiceClient;
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!("maxent-uds-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("policy.sock");
        let opts = || ServerOptions {
            uds: Some(path.clone()),
            ..Default::default()
        };
        let start = || {
            LearnerServer::start_with(
                "127.0.0.1:0".parse().unwrap(),
                PolicySpec::default(),
                opts(),
            )
        };
        // A stale socket: bound, then its listener dropped (the file stays behind).
        drop(std::os::unix::net::UnixListener::bind(&path).unwrap());
        assert!(path.exists());
        let h = start().expect("start over a stale socket file");
        let sac = crate::inference::tests::pendulum_policy();
        h.publish(1, sac.policy_bytes().unwrap()).unwrap();
        assert_eq!(h.uds_url(), Some(format!("unix:{}", path.display())));
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o660);
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        let act = |url: String| {
            rt.block_on(async move {
                let ch = tonic::transport::Endpoint::from_shared(url)
                    .unwrap()
                    .connect()
                    .await
                    .unwrap();
                PolicyServiceClient::new(ch)
                    .act(ActRequest {
                        observations: vec![0.1, 0.9, -0.5],
                        batch_size: 1,
                        deterministic: true,
                    })
                    .await
                    .unwrap()
                    .into_inner()
            })
        };
        let (tcp, unix) = (act(h.url()), act(h.uds_url().unwrap()));
        assert_eq!(unix.actions.len(), 1);
        assert_eq!(tcp.actions, unix.actions);
        assert_eq!((tcp.policy_version, unix.policy_version), (1, 1));

        let e = start().unwrap_err();
        assert!(
            e.to_string().contains("listening on this socket already"),
            "{e}"
        );
        assert_eq!(
            act(h.uds_url().unwrap()).actions,
            tcp.actions,
            "still served"
        );

        h.shutdown();
        assert!(!path.exists(), "shutdown removes the socket file");
        std::fs::write(&path, b"not a socket").unwrap();
        let e = start().unwrap_err();
        assert!(e.to_string().contains("not a socket"), "{e}");
        assert_eq!(std::fs::read(&path).unwrap(), b"not a socket");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// One stream sends three times `ACT_STREAM_IN_FLIGHT` requests (every 97th a bad one)
    /// before reading any answer: the server stops reading at the bound, the engine answers
    /// straight into the stream, and each id gets exactly one answer, in time.
    #[test]
    fn act_stream_answers_every_request_past_its_in_flight_bound() {
        use maxent_proto::v1::policy_service_client::PolicyServiceClient;
        let sac = crate::inference::tests::pendulum_policy();
        let h = LearnerServer::start("127.0.0.1:0".parse().unwrap(), PolicySpec::default())
            .expect("start");
        h.publish(1, sac.policy_bytes().unwrap()).unwrap();
        let (rt, ch) = connect(&h);
        let n = 3 * ACT_STREAM_IN_FLIGHT as u64;
        let bad = |id: u64| id.is_multiple_of(97);
        rt.block_on(async {
            let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
            for id in 0..n {
                let width = if bad(id) { 2 } else { 3 };
                tx.send(ActStreamRequest {
                    id,
                    request: Some(ActRequest {
                        observations: vec![0.25; width],
                        batch_size: 1,
                        deterministic: id.is_multiple_of(2),
                    }),
                })
                .unwrap();
            }
            drop(tx);
            let mut answers = PolicyServiceClient::new(ch)
                .act_stream(tokio_stream::wrappers::UnboundedReceiverStream::new(rx))
                .await
                .unwrap()
                .into_inner();
            let mut seen = vec![false; n as usize];
            let read_all = async {
                while let Some(a) = answers.message().await.unwrap() {
                    assert!(
                        !std::mem::replace(&mut seen[a.id as usize], true),
                        "{}",
                        a.id
                    );
                    if bad(a.id) {
                        assert_eq!(a.code, tonic::Code::InvalidArgument as u32, "{}", a.id);
                    } else {
                        assert_eq!(a.code, 0, "{}: {}", a.id, a.message);
                        assert_eq!(a.response.unwrap().actions.len(), 1);
                    }
                }
            };
            tokio::time::timeout(Duration::from_secs(60), read_all)
                .await
                .expect("every answer within 60 s");
            let missing = seen.iter().filter(|s| !**s).count();
            assert_eq!(missing, 0, "requests never answered");
        });
        h.shutdown();
    }

    /// With a token set, every PolicyService call without it (or with a wrong one) gets
    /// UNAUTHENTICATED, Info and health answer anyway, and the right token gets the spec and
    /// the weight stream.
    #[test]
    fn token_guards_policy_calls_but_not_info() {
        use maxent_proto::serving::{health_pb, ClientSecurity};
        use maxent_proto::v1::learner_service_client::LearnerServiceClient;
        use maxent_proto::v1::policy_service_client::PolicyServiceClient;
        let opts = ServerOptions {
            security: Security {
                token: Some("s3cret".into()),
                tls: None,
                insecure: false,
            },
            no_act: Some("not a policy".into()),
            ..Default::default()
        };
        let h =
            LearnerServer::start_with("127.0.0.1:0".parse().unwrap(), PolicySpec::default(), opts)
                .expect("start");
        h.publish(7, vec![1, 2, 3]).unwrap();
        let (rt, ch) = connect(&h);
        rt.block_on(async {
            let unauth = |e: Status, what: &str| {
                assert_eq!(e.code(), tonic::Code::Unauthenticated, "{what}: {e:?}");
            };
            for token in [None, Some("wrong")] {
                let sec = match token {
                    Some(t) => ClientSecurity::default().with_token(t),
                    None => ClientSecurity::default(),
                };
                let mut c =
                    PolicyServiceClient::with_interceptor(ch.clone(), sec.interceptor().unwrap());
                unauth(c.get_spec(GetSpecRequest {}).await.unwrap_err(), "GetSpec");
                match c.stream_weights(StreamWeightsRequest::default()).await {
                    Ok(_) => panic!("StreamWeights answered without the token"),
                    Err(e) => unauth(e, "StreamWeights"),
                }
                // The token is checked before anything else Act does.
                let e = c.act(ActRequest::default()).await.unwrap_err();
                unauth(e, "Act");
            }
            let info = LearnerServiceClient::new(ch.clone())
                .info(LearnerInfoRequest {})
                .await
                .unwrap()
                .into_inner();
            assert_eq!(info.policy_version, 7);
            let r = health_pb::health_client::HealthClient::new(ch.clone())
                .check(health_pb::HealthCheckRequest {
                    service: "maxent.v1.PolicyService".into(),
                })
                .await;
            assert!(r.is_ok(), "{r:?}");
            let sec = ClientSecurity::default().with_token("s3cret");
            let mut c = PolicyServiceClient::with_interceptor(ch, sec.interceptor().unwrap());
            let spec = c.get_spec(GetSpecRequest {}).await.unwrap().into_inner();
            assert_eq!(spec.policy_version, 7);
            let mut s = c
                .stream_weights(StreamWeightsRequest::default())
                .await
                .unwrap()
                .into_inner();
            let w = s.message().await.unwrap().expect("the latest weights");
            assert_eq!((w.version, &w.safetensors[..]), (7, &[1u8, 2, 3][..]));
            let e = c.act(ActRequest::default()).await.unwrap_err();
            assert_eq!(e.code(), tonic::Code::FailedPrecondition);
        });
        h.shutdown();
    }

    #[test]
    fn publish_rejects_non_increasing_versions() {
        let h = LearnerServer::start("127.0.0.1:0".parse().unwrap(), PolicySpec::default())
            .expect("start");
        h.publish(3, vec![1, 2, 3]).expect("first publish");
        assert!(matches!(
            h.publish(3, vec![]),
            Err(ServerError::VersionNotIncreasing {
                version: 3,
                last: 3
            })
        ));
        assert_eq!(h.policy_version(), 3);
        assert_eq!(h.info().policy_version, 3);
        h.shutdown();
        h.shutdown();
    }
}
