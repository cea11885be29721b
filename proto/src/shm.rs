//! Request-response over iceoryx2 shared memory, for processes on one host (`shm://NAME`).
//!
//! Opaque byte messages go from a [`ShmClient`] to the one [`ShmServer`] bound to a name, and
//! every request gets exactly one answer: the response is the acknowledgement, so nothing is
//! lost silently (iceoryx2's publish-subscribe defaults drop data; see STACK-NOTES.md). The
//! caller puts prost-encoded protobuf messages in the bytes.
//!
//! # Names
//!
//! An endpoint `NAME` (ASCII letters, digits and `-_./`, at most 200 bytes) owns three iceoryx2
//! services, listed by [`ServiceNames::new`]:
//!
//! | service | pattern | what it carries |
//! |---|---|---|
//! | `maxent/NAME/rpc` | request-response, `[u8]` with `FrameRequest`/`FrameResponse` user headers | the frames |
//! | `maxent/NAME/to-server` | event | clients wake the server after sending a frame |
//! | `maxent/NAME/to-client` | event | the server wakes exactly the client it answered |
//!
//! # Waiting
//!
//! Both sides block on iceoryx2 [`Listener`]s (unix datagram sockets underneath). Only right
//! after traffic do they poll for [`ShmOptions::spin`] (default 50 µs, yielding the CPU between
//! polls) before blocking, which on back-to-back calls avoids waking a sleeping core. An idle
//! server wakes once per [`ShmOptions::tick`] (default 100 ms) to look at its stop flag and
//! uses about 0.1% of a core (measured).
//!
//! # Large messages
//!
//! iceoryx2 sizes every sample pool for the worst case: each client's request pool holds 3
//! samples, the server's response pool `6 × max_clients` (192 by default), all of the largest
//! size sent so far. Pools start at 4 KiB per sample and grow in powers of two
//! (`AllocationStrategy::PowerOfTwo`) when a larger sample is sent; the pages become resident as
//! samples are used. Letting samples grow to 16 MiB would make the server's pool 6 GiB, far over
//! the 64 MB /dev/shm of a default Docker container. Samples are therefore capped at
//! [`ShmOptions::frame_size`] (default 255 KiB, so a pool bucket is 256 KiB: at most 48 MiB for
//! the server, 768 KiB per client). Longer messages go as several frames of one call: the
//! request in consecutive frames that the server acknowledges with `CONTINUE`, then the response
//! in frames the client fetches one by one. Up to [`ShmOptions::max_payload`] (default 64 MiB)
//! is supported either way; beyond it the caller gets [`ShmError::RequestTooLarge`] or
//! [`ShmError::ResponseTooLarge`]. A server keeps a multi-frame call's bytes in ordinary memory
//! until the call completes (at most `max_clients × max_payload` in the worst case).
//!
//! # Failures
//!
//! A call never hangs: it returns within its timeout ([`ShmError::Timeout`]) or earlier with
//! [`ShmError::Unavailable`] when no server is bound or the server died. While a call waits, the
//! client runs iceoryx2's dead-node cleanup once per tick, which removes a SIGKILLed server and
//! makes the call fail within about one tick (100 ms) of the kill; a call that starts while the
//! server is dead fails at once. A server restarted under the same name is used by existing
//! clients on their next call without any reconnect step. A call that times out has an unknown
//! outcome (like gRPC's `DEADLINE_EXCEEDED`); a request whose client gave up before the server
//! read it is not handed to the handler.
//!
//! # Quality of service
//!
//! The private functions `rpc_service` and `event_service` are the single place where the QoS
//! is set (their comments give the reasons), and both sides call them. `max_clients` in
//! [`ShmOptions`] must be the same in every process using the name: iceoryx2 rejects a process
//! that asks for more than the creator configured ([`ShmError::Incompatible`]). The other
//! options only affect the local process.
//!
//! # iceoryx2 configuration and logging
//!
//! Nodes are built with an explicit [`Config`]: iceoryx2's defaults, or the TOML file named by
//! `MAXENT_IOX2_CONFIG` if that variable is set. iceoryx2's own lookup of config files (and its
//! "No config file was loaded" warning) is thereby skipped. On first use this module also sets
//! iceoryx2's log level from `IOX2_LOG_LEVEL`, or to `Warn` when that is unset, so the console
//! only shows iceoryx2 messages that matter (iceoryx2 logs to stderr by itself, not through
//! `tracing`). Nodes do not install signal handlers
//! (`SignalHandlingMode::Disabled`): SIGINT/SIGTERM stay with the application.

use std::collections::HashMap;
use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::client::Client;
use iceoryx2::port::listener::{Listener, ListenerCreateError, ListenerWaitError};
use iceoryx2::port::notifier::{ListenerKey, Notifier, NotifierCreateError, NotifierNotifyError};
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::request_response::{
    RequestResponseOpenError, RequestResponseOpenOrCreateError,
};
use iceoryx2::service::port_factory::{event, request_response};

/// The iceoryx2 service flavour used throughout: inter-process, with thread-safe ports so that
/// [`ShmClient`] and [`ShmServer`] are `Send + Sync`.
type Ipc = ipc_threadsafe::Service;
type RpcFactory = request_response::PortFactory<Ipc, [u8], FrameRequest, [u8], FrameResponse>;
type EventFactory = event::PortFactory<Ipc>;
type RpcClient = Client<Ipc, [u8], FrameRequest, [u8], FrameResponse>;
type RpcServer = Server<Ipc, [u8], FrameRequest, [u8], FrameResponse>;
type Active = ActiveRequest<Ipc, [u8], FrameRequest, [u8], FrameResponse>;
type Pending = PendingResponse<Ipc, [u8], FrameRequest, [u8], FrameResponse>;

/// Prefix of every service name this module creates.
pub const SERVICE_PREFIX: &str = "maxent/";
/// Longest endpoint name accepted (iceoryx2 allows 255 bytes for the whole service name).
pub const MAX_NAME_LEN: usize = 200;
/// Size the sample pools start with; they grow in powers of two up to one frame.
const INITIAL_SLICE_LEN: usize = 4096;
/// Requests handled per drain of the server queue before the stop flag is looked at again.
const MAX_DRAIN: usize = 1024;
/// How often the server drops expired partial calls and cleans up after dead peers (a scan of
/// all iceoryx2 nodes, well under a millisecond).
const HOUSEKEEPING_PERIOD: Duration = Duration::from_secs(2);
/// Largest event id the event services admit (notifiers send their default id; listeners only
/// care that something arrived).
const EVENT_ID_MAX: usize = 8;

/// Everything that can go wrong on either side of the transport. Nothing in this module panics
/// on input from another process; such input ends up here.
#[derive(Debug, thiserror::Error)]
pub enum ShmError {
    /// The endpoint name cannot be turned into service names.
    #[error("invalid shm endpoint name {name:?}: {reason}")]
    InvalidName {
        /// The name as given.
        name: String,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// [`ShmOptions`] out of range.
    #[error("invalid shm options: {0}")]
    InvalidOptions(String),
    /// No server is bound to the name, or it died during the call.
    #[error("shm endpoint {name:?} is unavailable: {reason}")]
    Unavailable {
        /// The endpoint name.
        name: String,
        /// Why the call gave up.
        reason: &'static str,
    },
    /// The server did not answer within the call's timeout.
    #[error("shm call to {name:?} timed out after {timeout:?}")]
    Timeout {
        /// The endpoint name.
        name: String,
        /// The timeout of the call.
        timeout: Duration,
    },
    /// The request is longer than the client's or the server's `max_payload`.
    #[error("shm request of {len} bytes exceeds the limit of {max} bytes")]
    RequestTooLarge {
        /// Length of the request.
        len: usize,
        /// The limit that was exceeded.
        max: usize,
    },
    /// The handler's response is longer than the server's or the client's `max_payload`.
    #[error("shm response of {len} bytes exceeds the limit of {max} bytes")]
    ResponseTooLarge {
        /// Length of the response.
        len: usize,
        /// The limit that was exceeded.
        max: usize,
    },
    /// Another live server is already bound to the name.
    #[error("shm endpoint {name:?} is already served by another process")]
    AddressInUse {
        /// The endpoint name.
        name: String,
    },
    /// The existing services were created with other QoS settings (see [`ShmOptions`]).
    #[error("shm endpoint {name:?} exists with incompatible settings: {detail}")]
    Incompatible {
        /// The endpoint name.
        name: String,
        /// iceoryx2's description of the mismatch.
        detail: String,
    },
    /// The service has no room for another client or node (raise `max_clients` everywhere).
    #[error("shm endpoint {name:?} is full: {detail}")]
    Capacity {
        /// The endpoint name.
        name: String,
        /// iceoryx2's description of the limit.
        detail: String,
    },
    /// Another thread is already running [`ShmServer::serve`] on this server.
    #[error("shm endpoint {name:?} is already being served by another thread")]
    Busy {
        /// The endpoint name.
        name: String,
    },
    /// The peer sent frames that do not fit together.
    #[error("shm protocol violation on {name:?}: {detail}")]
    Protocol {
        /// The endpoint name.
        name: String,
        /// What did not fit.
        detail: String,
    },
    /// An iceoryx2 operation failed for another reason.
    #[error("iceoryx2 {op} failed for {name:?}: {detail}")]
    Ipc {
        /// The endpoint name.
        name: String,
        /// The operation that failed.
        op: &'static str,
        /// iceoryx2's error, formatted.
        detail: String,
    },
}

/// Settings of one endpoint. Use the same value in every process that uses the name;
/// `max_clients` must match, the rest only affects the local process.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShmOptions {
    /// Client ports the endpoint admits (one per [`ShmClient`], across all processes).
    /// Default 32. The server's response pool holds `6 × max_clients` frames.
    pub max_clients: usize,
    /// Longest request or response, in bytes. Default 64 MiB.
    pub max_payload: usize,
    /// Largest number of payload bytes in one shared-memory sample; longer messages are split.
    /// Default 255 KiB, which with iceoryx2's headers fits a 256 KiB pool bucket.
    pub frame_size: usize,
    /// How often an idle server wakes (stop flag, cleanup) and how often a waiting client checks
    /// for a dead server. Default 100 ms.
    pub tick: Duration,
    /// How long the server keeps a half-transferred multi-frame call. Default 30 s.
    pub partial_ttl: Duration,
    /// How long to poll, yielding the CPU between polls, before blocking: a client after it
    /// sent a frame, a server after it answered one. On back-to-back traffic this saves waking
    /// a sleeping core (tens of µs in a VM); it costs at most this much CPU per call and nothing
    /// when idle. Zero blocks at once. Default 50 µs.
    pub spin: Duration,
}

impl Default for ShmOptions {
    fn default() -> Self {
        Self {
            max_clients: 32,
            max_payload: 64 << 20,
            frame_size: (255 << 10),
            tick: Duration::from_millis(100),
            partial_ttl: Duration::from_secs(30),
            spin: Duration::from_micros(50),
        }
    }
}

impl ShmOptions {
    fn validate(&self) -> Result<(), ShmError> {
        let bad = |m: String| Err(ShmError::InvalidOptions(m));
        if self.max_clients == 0 || self.max_clients > 4096 {
            return bad(format!("max_clients {} not in 1..=4096", self.max_clients));
        }
        if self.frame_size < 1024 || self.frame_size > (64 << 20) {
            return bad(format!(
                "frame_size {} not in 1 KiB..=64 MiB",
                self.frame_size
            ));
        }
        if self.spin > Duration::from_millis(10) {
            return bad(format!("spin {:?} over 10 ms", self.spin));
        }
        if self.tick.is_zero() || self.tick > Duration::from_secs(10) {
            return bad(format!("tick {:?} not in (0, 10 s]", self.tick));
        }
        if self.partial_ttl.is_zero() {
            return bad("partial_ttl must be positive".into());
        }
        Ok(())
    }
}

/// The iceoryx2 service names that endpoint `name` uses (see the module docs).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceNames {
    /// `maxent/NAME/rpc`: the request-response service carrying the frames.
    pub rpc: String,
    /// `maxent/NAME/to-server`: event service the clients notify.
    pub to_server: String,
    /// `maxent/NAME/to-client`: event service the server notifies.
    pub to_client: String,
}

impl ServiceNames {
    /// Derives the service names of an endpoint, or says why `name` is not acceptable.
    pub fn new(name: &str) -> Result<Self, ShmError> {
        let invalid = |reason| {
            Err(ShmError::InvalidName {
                name: name.to_string(),
                reason,
            })
        };
        if name.is_empty() {
            return invalid("empty");
        }
        if name.len() > MAX_NAME_LEN {
            return invalid("longer than 200 bytes");
        }
        if !name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"-_./".contains(&b))
        {
            return invalid("only ASCII letters, digits and -_./ are allowed");
        }
        if name.starts_with('/') || name.ends_with('/') || name.contains("//") {
            return invalid("empty path segment");
        }
        Ok(Self {
            rpc: format!("{SERVICE_PREFIX}{name}/rpc"),
            to_server: format!("{SERVICE_PREFIX}{name}/to-server"),
            to_client: format!("{SERVICE_PREFIX}{name}/to-client"),
        })
    }
}

/// What a request frame asks for.
mod kind {
    /// Bytes `offset..offset+len` of a request of `total_len` bytes.
    pub const PUT: u32 = 0;
    /// The response bytes starting at `offset`, for a response longer than one frame.
    pub const FETCH: u32 = 1;
}

/// What a response frame says.
mod status {
    /// Bytes `offset..offset+len` of a response of `total_len` bytes.
    pub const OK: u32 = 0;
    /// The request frame was stored; send the next one.
    pub const CONTINUE: u32 = 1;
    /// The request is too long: `total_len` is its length, `offset` the server's limit.
    pub const REQUEST_TOO_LARGE: u32 = 2;
    /// The response is too long: `total_len` is its length, `offset` the server's limit.
    pub const RESPONSE_TOO_LARGE: u32 = 3;
    /// The frame does not continue the call the server has on record.
    pub const BAD_FRAME: u32 = 4;
    /// The server has no record of the call (restarted, or the call expired).
    pub const UNKNOWN_CALL: u32 = 5;
    /// The server could not allocate the buffer for the request.
    pub const OUT_OF_MEMORY: u32 = 6;
}

/// User header of a request frame (part of the wire format; `repr(C)`, shared memory).
#[derive(Debug, Default, Clone, Copy, ZeroCopySend)]
#[type_name("maxent.shm.FrameRequest.v1")]
#[repr(C)]
struct FrameRequest {
    /// High half of the client's wake-up listener id, so the server wakes only this client.
    listener_hi: u64,
    /// Low half of the listener id.
    listener_lo: u64,
    /// Numbers the calls of one client; all frames of a call carry the same id.
    call_id: u64,
    /// Length of the whole request.
    total_len: u64,
    /// Offset of this frame's bytes in the request (`PUT`) or of the wanted response bytes
    /// (`FETCH`).
    offset: u64,
    /// `PUT` (0) or `FETCH` (1).
    kind: u32,
    /// Always 0.
    reserved: u32,
}

/// User header of a response frame (part of the wire format; `repr(C)`, shared memory).
#[derive(Debug, Default, Clone, Copy, ZeroCopySend)]
#[type_name("maxent.shm.FrameResponse.v1")]
#[repr(C)]
struct FrameResponse {
    /// The call this frame answers.
    call_id: u64,
    /// Length of the whole response (or, for errors, the offending length).
    total_len: u64,
    /// Offset of this frame's bytes in the response (or, for errors, the limit).
    offset: u64,
    /// `OK`, `CONTINUE` or an error code (see the `status` constants in the source).
    status: u32,
    /// Always 0.
    reserved: u32,
}

// ---------------------------------------------------------------------------------------------
// iceoryx2 setup shared by both sides
// ---------------------------------------------------------------------------------------------

/// The iceoryx2 config every node of this crate is built with (see the module docs); the
/// weight broadcast (`crate::weights`) uses it too.
pub(crate) fn iox_config() -> &'static Config {
    static CONFIG: OnceLock<Config> = OnceLock::new();
    CONFIG.get_or_init(|| {
        set_log_level_from_env_or(LogLevel::Warn);
        let Some(path) = std::env::var_os("MAXENT_IOX2_CONFIG") else {
            return Config::default();
        };
        let loaded = path
            .to_str()
            .and_then(|p| FilePath::new(p.as_bytes()).ok())
            .ok_or_else(|| "not a valid path".to_string())
            .and_then(|p| Config::from_file(&p).map_err(|e| format!("{e:?}")));
        match loaded {
            Ok(config) => config,
            Err(e) => {
                tracing::warn!(?path, error = %e, "MAXENT_IOX2_CONFIG unusable, using iceoryx2 defaults");
                Config::default()
            }
        }
    })
}

fn ipc_err(name: &str, op: &'static str, e: &dyn fmt::Debug) -> ShmError {
    ShmError::Ipc {
        name: name.to_string(),
        op,
        detail: format!("{e:?}"),
    }
}

pub(crate) fn new_node(name: &str, role: &str) -> Result<Node<Ipc>, ShmError> {
    let node_name = NodeName::new(role).map_err(|e| ipc_err(name, "node name", &e))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(iox_config())
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(|e| ipc_err(name, "node creation", &e))
}

pub(crate) fn service_name(name: &str, service: &str) -> Result<ServiceName, ShmError> {
    ServiceName::new(service).map_err(|_| ShmError::InvalidName {
        name: name.to_string(),
        reason: "not accepted by iceoryx2 as a service name",
    })
}

/// Opens or creates the request-response service of an endpoint. THE place where its QoS is
/// set; client and server both come through here, so they agree.
///
/// - one server (`max_servers = 1`): every request is answered exactly once, and a second live
///   server is refused ([`ShmError::AddressInUse`]);
/// - one request in flight per client, one response per request, each read at once: every
///   buffer, loan and borrow limit is 1, which keeps the preallocated pools minimal;
/// - safe overflow on for requests: with one request in flight per client, the only request
///   that can be overwritten in the server's queue is one its client already gave up on, so the
///   client never blocks on a stuck server and nothing live is lost;
/// - safe overflow off for responses (a response can never meet a full buffer anyway);
/// - no fire-and-forget: a request whose client left is dropped, not handled.
fn rpc_service(node: &Node<Ipc>, name: &str, opts: &ShmOptions) -> Result<RpcFactory, ShmError> {
    let names = ServiceNames::new(name)?;
    node.service_builder(&service_name(name, &names.rpc)?)
        .request_response::<[u8], [u8]>()
        .request_user_header::<FrameRequest>()
        .response_user_header::<FrameResponse>()
        .enable_safe_overflow_for_requests(true)
        .enable_safe_overflow_for_responses(false)
        .enable_fire_and_forget_requests(false)
        .max_active_requests_per_client(1)
        .max_loaned_requests(1)
        .max_response_buffer_size(1)
        .max_borrowed_responses_per_pending_response(1)
        .max_servers(1)
        .max_clients(opts.max_clients)
        .max_nodes(max_nodes(opts))
        .open_or_create()
        .map_err(|e| open_error(name, e))
}

/// Which way an event service wakes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Wake {
    /// Clients notify, the server listens.
    ToServer,
    /// The server notifies, each client listens.
    ToClient,
}

/// Opens or creates one of the two event services of an endpoint, with its QoS: a port for
/// every client, and on the server side room for the live server, a killed one that is not
/// cleaned up yet, and a second `bind` that is about to be refused.
fn event_service(
    node: &Node<Ipc>,
    name: &str,
    opts: &ShmOptions,
    wake: Wake,
) -> Result<EventFactory, ShmError> {
    let names = ServiceNames::new(name)?;
    let (service, listeners, notifiers) = match wake {
        Wake::ToServer => (names.to_server, 3, opts.max_clients),
        Wake::ToClient => (names.to_client, opts.max_clients, 2),
    };
    node.service_builder(&service_name(name, &service)?)
        .event()
        .max_listeners(listeners)
        .max_notifiers(notifiers)
        .max_nodes(max_nodes(opts))
        .event_id_max_value(EVENT_ID_MAX)
        .disable_deadline()
        .disable_notifier_created_event()
        .disable_notifier_dropped_event()
        .disable_notifier_dead_event()
        .open_or_create()
        .map_err(|e| event_open_error(name, e))
}

/// Every client has its own node; the server one, and a dead server one more until cleaned.
fn max_nodes(opts: &ShmOptions) -> usize {
    opts.max_clients + 4
}

fn open_error(name: &str, e: RequestResponseOpenOrCreateError) -> ShmError {
    use RequestResponseOpenError as E;
    let detail = format!("{e:?}");
    let name = name.to_string();
    match e {
        RequestResponseOpenOrCreateError::RequestResponseOpenError(
            E::ExceedsMaxNumberOfNodes | E::DoesNotSupportRequestedAmountOfNodes,
        ) => ShmError::Capacity { name, detail },
        RequestResponseOpenOrCreateError::RequestResponseOpenError(
            E::DoesNotSupportRequestedAmountOfClientRequestLoans
            | E::DoesNotSupportRequestedAmountOfActiveRequestsPerClient
            | E::DoesNotSupportRequestedResponseBufferSize
            | E::DoesNotSupportRequestedAmountOfServers
            | E::DoesNotSupportRequestedAmountOfClients
            | E::DoesNotSupportRequestedAmountOfBorrowedResponsesPerPendingResponse
            | E::IncompatibleRequestOrResponseType
            | E::IncompatibleAttributes
            | E::IncompatibleMessagingPattern
            | E::IncompatibleOverflowBehaviorForRequests
            | E::IncompatibleOverflowBehaviorForResponses
            | E::IncompatibleBehaviorForFireAndForgetRequests
            | E::VersionMismatch,
        ) => ShmError::Incompatible { name, detail },
        _ => ShmError::Ipc {
            name,
            op: "opening the request-response service",
            detail,
        },
    }
}

pub(crate) fn event_open_error(name: &str, e: EventOpenOrCreateError) -> ShmError {
    use iceoryx2::service::builder::event::EventOpenError as E;
    let detail = format!("{e:?}");
    let name = name.to_string();
    match e {
        EventOpenOrCreateError::EventOpenError(E::ExceedsMaxNumberOfNodes) => {
            ShmError::Capacity { name, detail }
        }
        EventOpenOrCreateError::EventOpenError(
            E::DoesNotSupportRequestedAmountOfNotifiers
            | E::DoesNotSupportRequestedAmountOfListeners
            | E::DoesNotSupportRequestedMaxEventId
            | E::DoesNotSupportRequestedAmountOfNodes
            | E::IncompatibleMessagingPattern
            | E::IncompatibleAttributes
            | E::IncompatibleDeadline
            | E::IncompatibleNotifierCreatedEvent
            | E::IncompatibleNotifierDroppedEvent
            | E::IncompatibleNotifierDeadEvent
            | E::VersionMismatch,
        ) => ShmError::Incompatible { name, detail },
        _ => ShmError::Ipc {
            name,
            op: "opening an event service",
            detail,
        },
    }
}

fn to_usize(v: u64) -> Option<usize> {
    usize::try_from(v).ok()
}

// ---------------------------------------------------------------------------------------------
// Server
// ---------------------------------------------------------------------------------------------

/// The server end of an endpoint. Bind once per name and host; call [`ShmServer::serve`] (or
/// [`ShmServer::serve_once`] from an event loop of your own) on one thread.
pub struct ShmServer {
    name: String,
    opts: ShmOptions,
    /// Boxed: iceoryx2 ports are kilobytes large, and a server may well sit in an enum.
    inner: Mutex<Box<ServerInner>>,
}

/// Fields drop in declaration order: ports before their services, services before the node.
struct ServerInner {
    server: RpcServer,
    wake_clients: Notifier<Ipc>,
    wakeups: Listener<Ipc>,
    _rpc: RpcFactory,
    _to_server: EventFactory,
    _to_client: EventFactory,
    node: Node<Ipc>,
    /// Wake-up listener of each client, by listener id.
    listener_keys: HashMap<u128, ListenerKey>,
    /// Multi-frame calls in progress, by client port id.
    partials: HashMap<u128, Partial>,
    last_housekeeping: Instant,
}

/// Sends a response frame: status, total length, offset, bytes.
type Reply<'a> = &'a dyn Fn(u32, u64, u64, &[u8]);

/// A multi-frame call the server is in the middle of.
struct Partial {
    call_id: u64,
    /// The request being assembled (`total` bytes once complete).
    request: Vec<u8>,
    request_total: usize,
    /// The response, while the client fetches it frame by frame.
    response: Option<Vec<u8>>,
    touched: Instant,
}

impl fmt::Debug for ShmServer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ShmServer")
            .field("name", &self.name)
            .field("opts", &self.opts)
            .finish_non_exhaustive()
    }
}

impl ShmServer {
    /// Creates (or takes over) the services of endpoint `name` and binds the one server port.
    /// Fails with [`ShmError::AddressInUse`] if another live server is bound; a dead one (its
    /// process was killed) is cleaned up first.
    pub fn bind(name: &str, opts: ShmOptions) -> Result<ShmServer, ShmError> {
        opts.validate()?;
        ServiceNames::new(name)?;
        let node = new_node(name, "maxent-shm-server")?;
        // A killed predecessor still holds the server slot until someone cleans it up; wait
        // for a cleanup another process may have started.
        node.blocking_cleanup_dead_nodes(Duration::from_millis(500));
        let rpc = rpc_service(&node, name, &opts)?;
        let to_server = event_service(&node, name, &opts, Wake::ToServer)?;
        let to_client = event_service(&node, name, &opts, Wake::ToClient)?;
        // The listener exists before the server port, so any client that sees the server can
        // also wake it.
        let wakeups = to_server
            .listener_builder()
            .create()
            .map_err(|e| ipc_err(name, "creating the server listener", &e))?;
        let wake_clients = to_client
            .notifier_builder()
            .create()
            .map_err(|e| ipc_err(name, "creating the server notifier", &e))?;
        let server = Self::create_server_port(&node, &rpc, name)?;
        Ok(ShmServer {
            name: name.to_string(),
            inner: Mutex::new(Box::new(ServerInner {
                server,
                wake_clients,
                wakeups,
                _rpc: rpc,
                _to_server: to_server,
                _to_client: to_client,
                node,
                listener_keys: HashMap::new(),
                partials: HashMap::new(),
                last_housekeeping: Instant::now(),
            })),
            opts,
        })
    }

    fn create_server_port(
        node: &Node<Ipc>,
        rpc: &RpcFactory,
        name: &str,
    ) -> Result<RpcServer, ShmError> {
        use iceoryx2::service::port_factory::server::ServerCreateError;
        let mut attempt = 0;
        loop {
            let created = rpc
                .server_builder()
                .initial_max_slice_len(INITIAL_SLICE_LEN)
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .max_loaned_responses_per_request(1)
                .backpressure_strategy(BackpressureStrategy::DiscardData)
                .create();
            match created {
                Ok(server) => return Ok(server),
                Err(ServerCreateError::ExceedsMaxSupportedServers) if attempt < 3 => {
                    // Perhaps a killed server whose port another process is still cleaning up.
                    attempt += 1;
                    node.blocking_cleanup_dead_nodes(Duration::from_millis(200));
                }
                Err(ServerCreateError::ExceedsMaxSupportedServers) => {
                    return Err(ShmError::AddressInUse {
                        name: name.to_string(),
                    })
                }
                Err(e) => return Err(ipc_err(name, "creating the server port", &e)),
            }
        }
    }

    /// The endpoint name this server is bound to.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Answers requests with `handler` until `stop` is set. The handler gets each complete
    /// request (for single-frame requests, a slice straight into shared memory) and returns the
    /// response. Waits event-based; notices `stop` within one [`ShmOptions::tick`].
    /// Returns [`ShmError::Busy`] if another thread is serving this server.
    pub fn serve(
        &self,
        mut handler: impl FnMut(&[u8]) -> Vec<u8>,
        stop: &AtomicBool,
    ) -> Result<(), ShmError> {
        let mut inner = self.try_lock()?;
        while !stop.load(Ordering::Relaxed) {
            self.step(&mut inner, &mut handler, self.opts.tick)?;
        }
        Ok(())
    }

    /// Handles the requests that are waiting, or waits up to `max_wait` for some and handles
    /// them; returns how many requests were answered. For embedding in another loop. Returns
    /// [`ShmError::Busy`] while another thread is in [`ShmServer::serve`].
    pub fn serve_once(
        &self,
        mut handler: impl FnMut(&[u8]) -> Vec<u8>,
        max_wait: Duration,
    ) -> Result<usize, ShmError> {
        let mut inner = self.try_lock()?;
        self.step(&mut inner, &mut handler, max_wait)
    }

    fn try_lock(&self) -> Result<MutexGuard<'_, Box<ServerInner>>, ShmError> {
        match self.inner.try_lock() {
            Ok(guard) => Ok(guard),
            // A handler panicked earlier. That must not make the endpoint unusable, and the
            // state is at worst a half-assembled call, which the next frame or expiry replaces.
            Err(std::sync::TryLockError::Poisoned(poisoned)) => Ok(poisoned.into_inner()),
            Err(std::sync::TryLockError::WouldBlock) => Err(ShmError::Busy {
                name: self.name.clone(),
            }),
        }
    }

    fn step(
        &self,
        inner: &mut ServerInner,
        handler: &mut dyn FnMut(&[u8]) -> Vec<u8>,
        max_wait: Duration,
    ) -> Result<usize, ShmError> {
        let started = Instant::now();
        let mut answered = self.drain(inner, handler);
        if answered > 0 && !self.opts.spin.is_zero() {
            // Catch the next frame of a busy client without going to sleep; bounded by `tick`
            // so that `serve` still sees its stop flag under constant load.
            let mut until = Instant::now() + self.opts.spin;
            while Instant::now() < until && started.elapsed() < self.opts.tick {
                let more = self.drain(inner, handler);
                if more > 0 {
                    answered += more;
                    until = Instant::now() + self.opts.spin;
                } else {
                    std::thread::yield_now();
                }
            }
        }
        if answered == 0 {
            match inner.wakeups.timed_wait(|_| {}, max_wait) {
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                Err(e) => return Err(ipc_err(&self.name, "waiting for requests", &e)),
            }
            answered = self.drain(inner, handler);
        }
        if inner.last_housekeeping.elapsed() >= HOUSEKEEPING_PERIOD {
            self.housekeeping(inner);
        }
        Ok(answered)
    }

    /// Handles queued requests, at most `MAX_DRAIN` of them.
    fn drain(&self, inner: &mut ServerInner, handler: &mut dyn FnMut(&[u8]) -> Vec<u8>) -> usize {
        let mut answered = 0;
        while answered < MAX_DRAIN {
            let active = match inner.server.receive() {
                Ok(Some(active)) => active,
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!(endpoint = %self.name, error = ?e, "shm server receive failed");
                    break;
                }
            };
            if !active.is_connected() {
                // The client gave up on this request before we got to it.
                continue;
            }
            let header = *active.user_header();
            self.handle(inner, &active, &header, handler);
            drop(active);
            let listener = (u128::from(header.listener_hi) << 64) | u128::from(header.listener_lo);
            self.wake(inner, listener);
            answered += 1;
        }
        answered
    }

    fn handle(
        &self,
        inner: &mut ServerInner,
        active: &Active,
        h: &FrameRequest,
        handler: &mut dyn FnMut(&[u8]) -> Vec<u8>,
    ) {
        let client = active.origin().value();
        let payload: &[u8] = active.payload();
        let reply = |status, total: u64, offset: u64, bytes: &[u8]| {
            let header = FrameResponse {
                call_id: h.call_id,
                total_len: total,
                offset,
                status,
                reserved: 0,
            };
            if let Err(e) = send_response(active, header, bytes) {
                tracing::warn!(endpoint = %self.name, error = ?e, "shm server could not send a response");
            }
        };
        let max = self.opts.max_payload as u64;
        match h.kind {
            kind::PUT => {
                let Some(total) = to_usize(h.total_len).filter(|&t| t <= self.opts.max_payload)
                else {
                    inner.partials.remove(&client);
                    return reply(status::REQUEST_TOO_LARGE, h.total_len, max, &[]);
                };
                if h.offset == 0 && payload.len() == total {
                    // The common case: the whole request in one frame, handled in place.
                    if !inner.partials.is_empty() {
                        inner.partials.remove(&client);
                    }
                    let response = handler(payload);
                    return self.respond(inner, client, h.call_id, response, &reply);
                }
                if h.offset == 0 {
                    let mut request = Vec::new();
                    if request.try_reserve_exact(total).is_err() {
                        inner.partials.remove(&client);
                        return reply(status::OUT_OF_MEMORY, h.total_len, 0, &[]);
                    }
                    inner.partials.insert(
                        client,
                        Partial {
                            call_id: h.call_id,
                            request,
                            request_total: total,
                            response: None,
                            touched: Instant::now(),
                        },
                    );
                }
                let Some(partial) = inner.partials.get_mut(&client) else {
                    return reply(status::UNKNOWN_CALL, 0, 0, &[]);
                };
                let fits = partial.call_id == h.call_id
                    && partial.response.is_none()
                    && partial.request_total == total
                    && to_usize(h.offset) == Some(partial.request.len())
                    && payload.len() <= total - partial.request.len();
                if !fits {
                    inner.partials.remove(&client);
                    return reply(status::BAD_FRAME, 0, 0, &[]);
                }
                partial.request.extend_from_slice(payload);
                partial.touched = Instant::now();
                if partial.request.len() < total {
                    return reply(status::CONTINUE, h.total_len, 0, &[]);
                }
                let request = std::mem::take(&mut partial.request);
                let response = handler(&request);
                drop(request);
                self.respond(inner, client, h.call_id, response, &reply);
            }
            kind::FETCH => {
                let Some(partial) = inner
                    .partials
                    .get_mut(&client)
                    .filter(|p| p.call_id == h.call_id)
                else {
                    return reply(status::UNKNOWN_CALL, 0, 0, &[]);
                };
                let Some(response) = partial.response.as_ref() else {
                    return reply(status::BAD_FRAME, 0, 0, &[]);
                };
                let Some(start) = to_usize(h.offset).filter(|&o| o < response.len()) else {
                    inner.partials.remove(&client);
                    return reply(status::BAD_FRAME, 0, 0, &[]);
                };
                let end = response.len().min(start + self.opts.frame_size);
                let done = end == response.len();
                reply(
                    status::OK,
                    response.len() as u64,
                    h.offset,
                    &response[start..end],
                );
                if done {
                    inner.partials.remove(&client);
                } else {
                    partial.touched = Instant::now();
                }
            }
            _ => reply(status::BAD_FRAME, 0, 0, &[]),
        }
    }

    /// Sends the first (often only) frame of a response; keeps the rest for `FETCH`es.
    fn respond(
        &self,
        inner: &mut ServerInner,
        client: u128,
        call_id: u64,
        response: Vec<u8>,
        reply: Reply<'_>,
    ) {
        let len = response.len() as u64;
        if response.len() > self.opts.max_payload {
            inner.partials.remove(&client);
            tracing::warn!(endpoint = %self.name, len, max = self.opts.max_payload, "shm handler returned a response over max_payload");
            return reply(
                status::RESPONSE_TOO_LARGE,
                len,
                self.opts.max_payload as u64,
                &[],
            );
        }
        if response.len() <= self.opts.frame_size {
            inner.partials.remove(&client);
            return reply(status::OK, len, 0, &response);
        }
        reply(status::OK, len, 0, &response[..self.opts.frame_size]);
        inner.partials.insert(
            client,
            Partial {
                call_id,
                request: Vec::new(),
                request_total: 0,
                response: Some(response),
                touched: Instant::now(),
            },
        );
    }

    /// Wakes the client whose wake-up listener has id `listener`.
    fn wake(&self, inner: &mut ServerInner, listener: u128) {
        for _ in 0..2 {
            let key = match inner.listener_keys.get(&listener) {
                Some(key) => *key,
                None => {
                    let mut found = None;
                    inner.wake_clients.for_each_listener(|mono, details| {
                        if details.listener_id.value() == listener {
                            found = Some(mono.listener_key());
                            CallbackProgression::Stop
                        } else {
                            CallbackProgression::Continue
                        }
                    });
                    // Not found: the client is gone; it would not read the response anyway.
                    let Some(key) = found else { return };
                    inner.listener_keys.insert(listener, key);
                    key
                }
            };
            match inner.wake_clients.notify_single_listener(&key) {
                Ok(()) => return,
                Err(NotifierNotifyError::InvalidListenerKey) => {
                    inner.listener_keys.remove(&listener);
                }
                Err(e) => {
                    tracing::debug!(endpoint = %self.name, error = ?e, "shm server could not wake a client");
                    return;
                }
            }
        }
    }

    fn housekeeping(&self, inner: &mut ServerInner) {
        inner.last_housekeeping = Instant::now();
        let ttl = self.opts.partial_ttl;
        inner.partials.retain(|_, p| p.touched.elapsed() < ttl);
        if inner.listener_keys.len() > 4 * self.opts.max_clients {
            inner.listener_keys.clear();
        }
        // Frees the slots of clients that were killed, so restarted ones find room.
        inner.node.try_cleanup_dead_nodes();
    }
}

fn send_response(active: &Active, header: FrameResponse, bytes: &[u8]) -> Result<(), String> {
    let mut response = active
        .loan_slice_uninit(bytes.len())
        .map_err(|e| format!("loan: {e:?}"))?;
    *response.user_header_mut() = header;
    response
        .write_from_slice(bytes)
        .send()
        .map_err(|e| format!("send: {e:?}"))
}

// ---------------------------------------------------------------------------------------------
// Client
// ---------------------------------------------------------------------------------------------

/// The client end of an endpoint. One call at a time per client (calls from several threads
/// on one `ShmClient` take turns); give each thread its own client for parallel calls. Each
/// client is one iceoryx2 node and counts once against `max_clients`.
pub struct ShmClient {
    name: String,
    opts: ShmOptions,
    inner: Mutex<ClientInner>,
}

struct ClientInner {
    /// `None` after an unexpected failure; rebuilt by the next call. Boxed: iceoryx2 ports
    /// are kilobytes large, and a client may well sit in an enum.
    conn: Option<Box<ClientConn>>,
    next_call: u64,
}

/// Fields drop in declaration order: ports before their services, services before the node.
struct ClientConn {
    client: RpcClient,
    wake_server: Notifier<Ipc>,
    wakeups: Listener<Ipc>,
    _rpc: RpcFactory,
    _to_server: EventFactory,
    _to_client: EventFactory,
    node: Node<Ipc>,
    /// Our wake-up listener id, split for the frame header.
    listener_hi: u64,
    listener_lo: u64,
}

impl fmt::Debug for ShmClient {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ShmClient")
            .field("name", &self.name)
            .field("opts", &self.opts)
            .finish_non_exhaustive()
    }
}

/// What an exchange of one frame pair produced.
enum Step {
    /// Request frame stored by the server.
    Continue,
    /// A response frame: total length of the response, and the bytes were appended.
    Data { total: usize },
}

impl ShmClient {
    /// Opens (creating if needed) the services of endpoint `name` and creates the client ports.
    /// Succeeds without a server; calls then fail with [`ShmError::Unavailable`] until one binds.
    pub fn connect(name: &str, opts: ShmOptions) -> Result<ShmClient, ShmError> {
        opts.validate()?;
        ServiceNames::new(name)?;
        let conn = ClientConn::open(name, &opts)?;
        Ok(ShmClient {
            name: name.to_string(),
            opts,
            inner: Mutex::new(ClientInner {
                conn: Some(Box::new(conn)),
                next_call: 1,
            }),
        })
    }

    /// The endpoint name this client talks to.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Sends `request` and returns the server's response, or an error within `timeout`:
    /// [`ShmError::Unavailable`] at once when no server is bound, soon after the server dies
    /// (within about one [`ShmOptions::tick`]), [`ShmError::Timeout`] otherwise. Time spent
    /// waiting for another thread's call on this client counts against the timeout.
    pub fn call(&self, request: &[u8], timeout: Duration) -> Result<Vec<u8>, ShmError> {
        let deadline = Instant::now() + timeout;
        if request.len() > self.opts.max_payload {
            return Err(ShmError::RequestTooLarge {
                len: request.len(),
                max: self.opts.max_payload,
            });
        }
        let mut inner = self.lock_until(deadline, timeout)?;
        let call_id = inner.next_call;
        inner.next_call = inner.next_call.wrapping_add(1);
        if inner.conn.is_none() {
            inner.conn = Some(Box::new(ClientConn::open(&self.name, &self.opts)?));
        }
        let Some(conn) = inner.conn.as_ref() else {
            return Err(ipc_err(&self.name, "connecting", &"no connection"));
        };
        let result = self.run_call(conn, call_id, request, deadline, timeout);
        if matches!(
            result,
            Err(ShmError::Ipc { .. } | ShmError::Protocol { .. })
        ) {
            // Start over with fresh ports; cheap compared with staying in an odd state.
            inner.conn = None;
        }
        result
    }

    /// Takes this client's lock, giving up at `deadline`. Only contended when threads share a
    /// client; then the waiting thread polls with growing sleeps (at most 1 ms).
    fn lock_until(
        &self,
        deadline: Instant,
        timeout: Duration,
    ) -> Result<MutexGuard<'_, ClientInner>, ShmError> {
        let mut nap = Duration::from_micros(20);
        loop {
            match self.inner.try_lock() {
                Ok(guard) => return Ok(guard),
                // A panic elsewhere while calling; the connection state is still usable.
                Err(std::sync::TryLockError::Poisoned(poisoned)) => {
                    return Ok(poisoned.into_inner())
                }
                Err(std::sync::TryLockError::WouldBlock) => {}
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(ShmError::Timeout {
                    name: self.name.clone(),
                    timeout,
                });
            }
            std::thread::sleep(nap.min(deadline - now));
            nap = (nap * 2).min(Duration::from_millis(1));
        }
    }

    fn run_call(
        &self,
        conn: &ClientConn,
        call_id: u64,
        request: &[u8],
        deadline: Instant,
        timeout: Duration,
    ) -> Result<Vec<u8>, ShmError> {
        let frame = self.opts.frame_size;
        let total = request.len() as u64;
        let mut response = Vec::new();
        let mut header = FrameRequest {
            listener_hi: conn.listener_hi,
            listener_lo: conn.listener_lo,
            call_id,
            total_len: total,
            offset: 0,
            kind: kind::PUT,
            reserved: 0,
        };
        // The request, frame by frame; the server answers the last one with the response.
        let mut sent = 0;
        let response_total = loop {
            let end = request.len().min(sent + frame);
            header.offset = sent as u64;
            let step = self.exchange(
                conn,
                header,
                &request[sent..end],
                deadline,
                timeout,
                &mut response,
            )?;
            sent = end;
            match step {
                Step::Continue if sent < request.len() => continue,
                Step::Data { total } if sent == request.len() => break total,
                Step::Continue => return Err(self.protocol("CONTINUE after the last frame")),
                Step::Data { .. } => return Err(self.protocol("response before the last frame")),
            }
        };
        // The rest of the response, if it did not fit one frame.
        header.kind = kind::FETCH;
        header.total_len = 0;
        while response.len() < response_total {
            header.offset = response.len() as u64;
            let before = response.len();
            match self.exchange(conn, header, &[], deadline, timeout, &mut response)? {
                Step::Data { total } if total == response_total && response.len() > before => {}
                Step::Data { total } => {
                    return Err(self.protocol(&format!(
                        "response frame for {total} bytes does not continue the response"
                    )));
                }
                Step::Continue => return Err(self.protocol("CONTINUE while fetching")),
            }
        }
        Ok(response)
    }

    /// Sends one request frame and waits for the response frame; appends its bytes to
    /// `response` when it carries data.
    fn exchange(
        &self,
        conn: &ClientConn,
        header: FrameRequest,
        bytes: &[u8],
        deadline: Instant,
        timeout: Duration,
        response: &mut Vec<u8>,
    ) -> Result<Step, ShmError> {
        let pending = conn.send(&self.name, header, bytes)?;
        if pending.number_of_server_connections() == 0 {
            return Err(self.unavailable("no server is bound to the name"));
        }
        match conn.wake_server.notify() {
            Ok(0) => {
                // The server's port is still registered but its listener is gone: it died.
                conn.node.try_cleanup_dead_nodes();
                return Err(self.unavailable("the server is not running"));
            }
            Ok(_) => {}
            Err(e) => return Err(ipc_err(&self.name, "waking the server", &e)),
        }
        let mut next_check = Instant::now() + self.opts.tick;
        let spin_until = Instant::now() + self.opts.spin;
        loop {
            if let Some(step) = self.try_receive(&pending, &header, response)? {
                return Ok(step);
            }
            if !pending.is_connected() {
                // The server let go of the request: it may have answered just before.
                if let Some(step) = self.try_receive(&pending, &header, response)? {
                    return Ok(step);
                }
                return Err(self.unavailable("the server went away during the call"));
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(ShmError::Timeout {
                    name: self.name.clone(),
                    timeout,
                });
            }
            if now < spin_until {
                // The answer usually comes within µs; polling avoids a sleep and a wake-up.
                std::thread::yield_now();
                continue;
            }
            if now >= next_check {
                // Removes a killed server, which disconnects `pending` (checked above).
                conn.node.try_cleanup_dead_nodes();
                next_check = now + self.opts.tick;
                continue;
            }
            match conn
                .wakeups
                .timed_wait(|_| {}, deadline.min(next_check) - now)
            {
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                Err(e) => return Err(ipc_err(&self.name, "waiting for the response", &e)),
            }
        }
    }

    fn try_receive(
        &self,
        pending: &Pending,
        request: &FrameRequest,
        response: &mut Vec<u8>,
    ) -> Result<Option<Step>, ShmError> {
        let Some(frame) = pending
            .receive()
            .map_err(|e| ipc_err(&self.name, "receiving the response", &e))?
        else {
            return Ok(None);
        };
        let h = *frame.user_header();
        let bytes: &[u8] = frame.payload();
        if h.call_id != request.call_id {
            return Err(self.protocol(&format!(
                "response for call {} while waiting for call {}",
                h.call_id, request.call_id
            )));
        }
        let len_or_max = |v: u64| to_usize(v).unwrap_or(usize::MAX);
        match h.status {
            status::OK => {
                let total = to_usize(h.total_len)
                    .ok_or_else(|| self.protocol("response length does not fit in memory"))?;
                if total > self.opts.max_payload {
                    return Err(ShmError::ResponseTooLarge {
                        len: total,
                        max: self.opts.max_payload,
                    });
                }
                let fits = to_usize(h.offset) == Some(response.len())
                    && response.len() + bytes.len() <= total
                    && (bytes.len() == total - response.len() || !bytes.is_empty());
                if !fits {
                    return Err(self.protocol(&format!(
                        "response frame at offset {} with {} of {} bytes does not fit after {} bytes",
                        h.offset,
                        bytes.len(),
                        total,
                        response.len()
                    )));
                }
                if response.is_empty() && response.try_reserve_exact(total).is_err() {
                    return Err(ipc_err(
                        &self.name,
                        "allocating the response buffer",
                        &total,
                    ));
                }
                response.extend_from_slice(bytes);
                Ok(Some(Step::Data { total }))
            }
            status::CONTINUE if request.kind == kind::PUT => Ok(Some(Step::Continue)),
            status::REQUEST_TOO_LARGE => Err(ShmError::RequestTooLarge {
                len: len_or_max(h.total_len),
                max: len_or_max(h.offset),
            }),
            status::RESPONSE_TOO_LARGE => Err(ShmError::ResponseTooLarge {
                len: len_or_max(h.total_len),
                max: len_or_max(h.offset),
            }),
            status::UNKNOWN_CALL => {
                Err(self.unavailable("the server has no record of the call (restarted or expired)"))
            }
            status::OUT_OF_MEMORY => {
                Err(self.unavailable("the server could not allocate memory for the request"))
            }
            other => Err(self.protocol(&format!("server answered with status {other}"))),
        }
    }

    fn unavailable(&self, reason: &'static str) -> ShmError {
        ShmError::Unavailable {
            name: self.name.clone(),
            reason,
        }
    }

    fn protocol(&self, detail: &str) -> ShmError {
        ShmError::Protocol {
            name: self.name.clone(),
            detail: detail.to_string(),
        }
    }
}

impl ClientConn {
    fn open(name: &str, opts: &ShmOptions) -> Result<ClientConn, ShmError> {
        use iceoryx2::service::port_factory::client::ClientCreateError;
        let node = new_node(name, "maxent-shm-client")?;
        let rpc = rpc_service(&node, name, opts)?;
        let to_server = event_service(&node, name, opts, Wake::ToServer)?;
        let to_client = event_service(&node, name, opts, Wake::ToClient)?;
        let full = |what: &str| ShmError::Capacity {
            name: name.to_string(),
            detail: format!("more than max_clients = {} {what}", opts.max_clients),
        };
        let wakeups = to_client.listener_builder().create().map_err(|e| match e {
            ListenerCreateError::ExceedsMaxSupportedListeners => full("client listeners"),
            e => ipc_err(name, "creating the client listener", &e),
        })?;
        let wake_server = to_server.notifier_builder().create().map_err(|e| match e {
            NotifierCreateError::ExceedsMaxSupportedNotifiers => full("client notifiers"),
            e => ipc_err(name, "creating the client notifier", &e),
        })?;
        let client = rpc
            .client_builder()
            .initial_max_slice_len(INITIAL_SLICE_LEN)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| match e {
                ClientCreateError::ExceedsMaxSupportedClients => full("clients"),
                e => ipc_err(name, "creating the client port", &e),
            })?;
        let id = wakeups.id().value();
        Ok(ClientConn {
            client,
            wake_server,
            wakeups,
            _rpc: rpc,
            _to_server: to_server,
            _to_client: to_client,
            node,
            listener_hi: (id >> 64) as u64,
            listener_lo: id as u64,
        })
    }

    fn send(&self, name: &str, header: FrameRequest, bytes: &[u8]) -> Result<Pending, ShmError> {
        let mut request = self
            .client
            .loan_slice_uninit(bytes.len())
            .map_err(|e| ipc_err(name, "loaning a request", &e))?;
        *request.user_header_mut() = header;
        request
            .write_from_slice(bytes)
            .send()
            .map_err(|e| ipc_err(name, "sending a request", &e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_prefixed_and_validated() {
        let n = ServiceNames::new("replay/0").unwrap();
        assert_eq!(n.rpc, "maxent/replay/0/rpc");
        assert_eq!(n.to_server, "maxent/replay/0/to-server");
        assert_eq!(n.to_client, "maxent/replay/0/to-client");
        for bad in ["", "a b", "/a", "a/", "a//b", "ü", &"x".repeat(201)] {
            assert!(
                matches!(ServiceNames::new(bad), Err(ShmError::InvalidName { .. })),
                "{bad:?} accepted"
            );
        }
    }

    #[test]
    fn handles_are_small() {
        // They end up in enums and structs of callers (clippy::large_enum_variant).
        assert!(std::mem::size_of::<ShmClient>() <= 256);
        assert!(std::mem::size_of::<ShmServer>() <= 256);
        fn send_sync<T: Send + Sync>() {}
        send_sync::<ShmClient>();
        send_sync::<ShmServer>();
    }

    #[test]
    fn options_are_validated() {
        assert!(ShmOptions::default().validate().is_ok());
        let opts = ShmOptions {
            frame_size: 10,
            ..ShmOptions::default()
        };
        assert!(matches!(opts.validate(), Err(ShmError::InvalidOptions(_))));
        let opts = ShmOptions {
            max_clients: 0,
            ..ShmOptions::default()
        };
        assert!(matches!(opts.validate(), Err(ShmError::InvalidOptions(_))));
    }
}
