//! [`ShmClient`]: the client end of an endpoint. A call sends the request frame by frame,
//! wakes the server, waits for each answer (spinning briefly, then blocking, checking for a
//! dead server once per tick), and fetches the rest of a long response.

use std::fmt;
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::client::Client;
use iceoryx2::port::listener::{Listener, ListenerCreateError, ListenerWaitError};
use iceoryx2::port::notifier::{Notifier, NotifierCreateError};
use iceoryx2::prelude::*;

use super::error::ipc_err;
use super::frame::{kind, status, to_usize, FrameRequest, FrameResponse};
use super::services::{
    event_service, new_node, rpc_service, EventFactory, Ipc, RpcFactory, Wake, INITIAL_SLICE_LEN,
};
use super::{ServiceNames, ShmError, ShmOptions};

type RpcClient = Client<Ipc, [u8], FrameRequest, [u8], FrameResponse>;
type Pending = PendingResponse<Ipc, [u8], FrameRequest, [u8], FrameResponse>;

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
