//! The iceoryx2 setup both sides of an endpoint share: the config every node is built with,
//! nodes, service names, and the request-response and event services with their QoS (the one
//! place it is set, so that client and server always agree).

use std::sync::OnceLock;

use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, request_response};

use super::error::{event_open_error, ipc_err, open_error};
use super::frame::{FrameRequest, FrameResponse};
use super::{ServiceNames, ShmError, ShmOptions};

/// The iceoryx2 service flavour used throughout: inter-process, with thread-safe ports so that
/// [`ShmClient`](super::ShmClient) and [`ShmServer`](super::ShmServer) are `Send + Sync`.
pub(super) type Ipc = ipc_threadsafe::Service;
pub(super) type RpcFactory =
    request_response::PortFactory<Ipc, [u8], FrameRequest, [u8], FrameResponse>;
pub(super) type EventFactory = event::PortFactory<Ipc>;

/// Size the sample pools start with; they grow in powers of two up to one frame.
pub(super) const INITIAL_SLICE_LEN: usize = 4096;
/// Largest event id the event services admit (notifiers send their default id; listeners only
/// care that something arrived).
const EVENT_ID_MAX: usize = 8;

/// The iceoryx2 config every node of this crate is built with (see the `shm` module docs); the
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
pub(super) fn rpc_service(
    node: &Node<Ipc>,
    name: &str,
    opts: &ShmOptions,
) -> Result<RpcFactory, ShmError> {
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
pub(super) enum Wake {
    /// Clients notify, the server listens.
    ToServer,
    /// The server notifies, each client listens.
    ToClient,
}

/// Opens or creates one of the two event services of an endpoint, with its QoS: a port for
/// every client, and on the server side room for the live server, a killed one that is not
/// cleaned up yet, and a second `bind` that is about to be refused.
pub(super) fn event_service(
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
