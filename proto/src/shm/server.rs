//! [`ShmServer`]: the one server bound to an endpoint. It answers every request frame,
//! assembles multi-frame requests, hands complete requests to the handler, and keeps long
//! responses for the client to fetch frame by frame.

use std::collections::HashMap;
use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use iceoryx2::active_request::ActiveRequest;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::{ListenerKey, Notifier, NotifierNotifyError};
use iceoryx2::port::server::Server;
use iceoryx2::prelude::*;

use super::error::ipc_err;
use super::frame::{kind, status, to_usize, FrameRequest, FrameResponse};
use super::services::{
    event_service, new_node, rpc_service, EventFactory, Ipc, RpcFactory, Wake, INITIAL_SLICE_LEN,
};
use super::{ServiceNames, ShmError, ShmOptions};

type RpcServer = Server<Ipc, [u8], FrameRequest, [u8], FrameResponse>;
type Active = ActiveRequest<Ipc, [u8], FrameRequest, [u8], FrameResponse>;

/// Requests handled per drain of the server queue before the stop flag is looked at again.
const MAX_DRAIN: usize = 1024;
/// How often the server drops expired partial calls and cleans up after dead peers (a scan of
/// all iceoryx2 nodes, well under a millisecond).
const HOUSEKEEPING_PERIOD: Duration = Duration::from_secs(2);

/// A handler whose answers may wait for one step shared by a round of requests (the replay
/// service's group commit: one fsync for every insert that arrived together).
///
/// The server hands each complete request of a round (the requests waiting when it looked,
/// at most 1024) to [`RoundHandler::handle`] in order, then calls [`RoundHandler::settle`] once
/// with their answers, which it may rewrite, and only then sends them.
pub trait RoundHandler {
    /// The answer to one complete request.
    fn handle(&mut self, request: &[u8]) -> Vec<u8>;
    /// After the round's last `handle` and before any of its answers is sent; `answers[i]`
    /// is the answer of the round's i-th `handle` call.
    fn settle(&mut self, answers: &mut [Vec<u8>]) {
        let _ = answers;
    }
}

/// A plain function as a [`RoundHandler`] that settles nothing.
struct EachRequest<F>(F);

impl<F: FnMut(&[u8]) -> Vec<u8>> RoundHandler for EachRequest<F> {
    fn handle(&mut self, request: &[u8]) -> Vec<u8> {
        (self.0)(request)
    }
}

/// A call whose answer waits for the end of its round.
struct Deferred {
    active: Active,
    header: FrameRequest,
    client: u128,
    /// Its answer's index in the round.
    index: usize,
}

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
        handler: impl FnMut(&[u8]) -> Vec<u8>,
        stop: &AtomicBool,
    ) -> Result<(), ShmError> {
        self.serve_rounds(&mut EachRequest(handler), stop)
    }

    /// [`ShmServer::serve`] with a [`RoundHandler`]: the answers of each round of requests
    /// are settled together before they are sent.
    pub fn serve_rounds(
        &self,
        handler: &mut dyn RoundHandler,
        stop: &AtomicBool,
    ) -> Result<(), ShmError> {
        let mut inner = self.try_lock()?;
        while !stop.load(Ordering::Relaxed) {
            self.step(&mut inner, handler, self.opts.tick)?;
        }
        Ok(())
    }

    /// Handles the requests that are waiting, or waits up to `max_wait` for some and handles
    /// them; returns how many requests were answered. For embedding in another loop. Returns
    /// [`ShmError::Busy`] while another thread is in [`ShmServer::serve`].
    pub fn serve_once(
        &self,
        handler: impl FnMut(&[u8]) -> Vec<u8>,
        max_wait: Duration,
    ) -> Result<usize, ShmError> {
        let mut inner = self.try_lock()?;
        self.step(&mut inner, &mut EachRequest(handler), max_wait)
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
        handler: &mut dyn RoundHandler,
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

    /// Handles queued requests, at most `MAX_DRAIN` of them, as one round: frames that need
    /// no handler are answered at once, the calls' answers after the handler settled them.
    fn drain(&self, inner: &mut ServerInner, handler: &mut dyn RoundHandler) -> usize {
        let mut answered = 0;
        let mut deferred: Vec<Deferred> = Vec::new();
        let mut answers: Vec<Vec<u8>> = Vec::new();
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
            answered += 1;
            match self.handle(inner, &active, &header, handler, &mut answers) {
                Some((client, index)) => deferred.push(Deferred {
                    active,
                    header,
                    client,
                    index,
                }),
                None => {
                    drop(active);
                    self.wake(inner, listener_of(&header));
                }
            }
        }
        if !answers.is_empty() {
            handler.settle(&mut answers);
        }
        for d in deferred {
            let response = std::mem::take(&mut answers[d.index]);
            let reply = |status, total: u64, offset: u64, bytes: &[u8]| {
                self.send(&d.active, &d.header, status, total, offset, bytes)
            };
            self.respond(inner, d.client, d.header.call_id, response, &reply);
            drop(d.active);
            self.wake(inner, listener_of(&d.header));
        }
        answered
    }

    /// Sends one response frame for the request with header `h`.
    fn send(
        &self,
        active: &Active,
        h: &FrameRequest,
        status: u32,
        total: u64,
        offset: u64,
        bytes: &[u8],
    ) {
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
    }

    fn handle(
        &self,
        inner: &mut ServerInner,
        active: &Active,
        h: &FrameRequest,
        handler: &mut dyn RoundHandler,
        answers: &mut Vec<Vec<u8>>,
    ) -> Option<(u128, usize)> {
        let client = active.origin().value();
        let payload: &[u8] = active.payload();
        let reply = |status, total: u64, offset: u64, bytes: &[u8]| {
            self.send(active, h, status, total, offset, bytes);
            None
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
                    answers.push(handler.handle(payload));
                    return Some((client, answers.len() - 1));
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
                answers.push(handler.handle(&request));
                Some((client, answers.len() - 1))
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
                None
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

/// The wake-up listener id a request names.
fn listener_of(h: &FrameRequest) -> u128 {
    (u128::from(h.listener_hi) << 64) | u128::from(h.listener_lo)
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
