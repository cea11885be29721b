//! Versioned policy-weight broadcast over iceoryx2 publish-subscribe, for processes on one host.
//!
//! One learner holds a [`WeightPublisher`] and publishes opaque blobs (safetensors, a few hundred
//! KB, at most [`MAX_BLOB_LEN`]) tagged with a rising version. Any number of actors (up to
//! [`MAX_SUBSCRIBERS`]) hold a [`WeightSubscriber`] and ask for the newest version they have not
//! seen yet. Semantics are latest-value: intermediate versions may be skipped, the newest one is
//! never lost and never torn (every blob carries a checksum that the subscriber verifies).
//!
//! # Names
//!
//! A broadcast `NAME` (same rules as [`crate::shm::ServiceNames`]) owns three iceoryx2 services:
//!
//! | service | pattern | what it carries |
//! |---|---|---|
//! | `maxent/NAME/weights` | publish-subscribe, `[u8]` with a `WeightHeader` user header | the blobs |
//! | `maxent/NAME/weights-ready` | event | the publisher wakes subscribers after a publish |
//! | `maxent/NAME/weights-join` | event | a new subscriber asks the publisher to deliver its history |
//!
//! # Quality of service
//!
//! Set in one place, the private function `blob_service`, which both sides call:
//!
//! - safe overflow on, subscriber buffer 1: a new blob replaces the one a slow subscriber has
//!   not read, so the publisher never blocks on a subscriber (dead or alive);
//! - history 1: a subscriber that connects after a publish still gets the current blob. iceoryx2
//!   delivers history only when the publisher updates its connections, so a subscriber notifies
//!   the `weights-join` event on connect and a background thread of the publisher answers with
//!   `update_connections` (it also does so once per [`TICK`] anyway);
//! - one borrowed sample per subscriber (blobs are copied out and released at once);
//! - two publishers: the live one and a killed one that nobody has cleaned up yet.
//!
//! The publisher's sample pool is sized by iceoryx2 for the worst case,
//! `MAX_SUBSCRIBERS × 2 + 2` samples of the largest blob so far (pools start at 4 KiB and grow
//! in powers of two): 42 × 512 KiB ≈ 21 MiB of address space in /dev/shm for a 270 KB blob, about
//! 1.3 GiB for a 16 MiB blob (pages become resident only as they are written).
//!
//! # Ordering and restarts
//!
//! Every blob carries the publisher's *epoch* (wall-clock nanoseconds when it was bound) and its
//! version. A subscriber orders blobs by `(epoch, version)`: within one publisher versions must
//! rise ([`WeightsError::VersionNotIncreasing`]); a restarted publisher has a later epoch, so its
//! blobs count as newer even when it starts its versions over, while stale blobs of a killed
//! predecessor are ignored.
//!
//! # Failures
//!
//! A SIGKILLed subscriber cannot block the publisher (safe overflow); the publisher's background
//! thread runs iceoryx2's dead-node cleanup once per [`CLEANUP_PERIOD`], waiting subscribers do
//! the same, so a killed process's ports are freed. Nodes are built with the explicit config and
//! log level of [`crate::shm`] (`MAXENT_IOX2_CONFIG`, `IOX2_LOG_LEVEL`) and without signal
//! handlers.

use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeOpenError, PublishSubscribeOpenOrCreateError,
};
use iceoryx2::service::port_factory::{event, publish_subscribe};

use crate::shm::{ServiceNames, ShmError};

type Ipc = ipc_threadsafe::Service;
type BlobFactory = publish_subscribe::PortFactory<Ipc, [u8], WeightHeader>;
type EventFactory = event::PortFactory<Ipc>;
type BlobPublisher = Publisher<Ipc, [u8], WeightHeader>;
type BlobSubscriber = Subscriber<Ipc, [u8], WeightHeader>;

/// Largest blob [`WeightPublisher::publish`] accepts (16 MiB).
pub const MAX_BLOB_LEN: usize = 16 << 20;
/// Subscriber ports a broadcast admits across all processes (16 actors plus room for killed
/// ones not cleaned up yet and for tools).
pub const MAX_SUBSCRIBERS: usize = 20;
/// How often the publisher's background thread updates connections without being asked.
pub const TICK: Duration = Duration::from_millis(100);
/// How often dead-node cleanup runs (publisher thread, waiting subscribers).
pub const CLEANUP_PERIOD: Duration = Duration::from_secs(1);
const MAX_PUBLISHERS: usize = 2;
const INITIAL_SLICE_LEN: usize = 4096;
const EVENT_ID_MAX: usize = 8;

/// Everything that can go wrong on either side. Nothing here panics on data from another
/// process; such data ends up as [`WeightsError::Corrupt`] or is skipped.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// The name cannot be turned into service names.
    #[error("invalid weights broadcast name {name:?}: {reason}")]
    InvalidName {
        /// The name as given.
        name: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The blob is longer than [`MAX_BLOB_LEN`].
    #[error("weights blob of {len} bytes exceeds the limit of {max} bytes")]
    TooLarge {
        /// Length of the blob.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// `publish` was called with a version not above the previous one.
    #[error("weights version {version} does not increase on {last}")]
    VersionNotIncreasing {
        /// The version given.
        version: u64,
        /// The last version this publisher published.
        last: u64,
    },
    /// The existing services were created with other settings.
    #[error("weights broadcast {name:?} exists with incompatible settings: {detail}")]
    Incompatible {
        /// The broadcast name.
        name: String,
        /// iceoryx2's description of the mismatch.
        detail: String,
    },
    /// No room for another publisher, subscriber or node.
    #[error("weights broadcast {name:?} is full: {detail}")]
    Capacity {
        /// The broadcast name.
        name: String,
        /// What ran out.
        detail: String,
    },
    /// A received blob failed its length or checksum test.
    #[error("corrupt weights blob on {name:?}: {detail}")]
    Corrupt {
        /// The broadcast name.
        name: String,
        /// What did not match.
        detail: String,
    },
    /// An iceoryx2 operation failed for another reason.
    #[error("iceoryx2 {op} failed for {name:?}: {detail}")]
    Ipc {
        /// The broadcast name.
        name: String,
        /// The operation that failed.
        op: &'static str,
        /// iceoryx2's error, formatted.
        detail: String,
    },
}

/// Setup failures of the shared iceoryx2 helpers in `crate::shm`, as weights errors.
impl From<ShmError> for WeightsError {
    fn from(e: ShmError) -> Self {
        match e {
            ShmError::InvalidName { name, reason } => WeightsError::InvalidName {
                name,
                reason: reason.to_string(),
            },
            ShmError::Incompatible { name, detail } => WeightsError::Incompatible { name, detail },
            ShmError::Capacity { name, detail } => WeightsError::Capacity { name, detail },
            ShmError::Ipc { name, op, detail } => WeightsError::Ipc { name, op, detail },
            other => WeightsError::Ipc {
                name: String::new(),
                op: "iceoryx2 setup",
                detail: other.to_string(),
            },
        }
    }
}

/// User header of a blob sample (wire format; `repr(C)`, in shared memory).
#[derive(Debug, Default, Clone, Copy, ZeroCopySend)]
#[type_name("maxent.weights.WeightHeader.v1")]
#[repr(C)]
pub struct WeightHeader {
    /// Publisher epoch: wall-clock nanoseconds when the publisher was bound.
    epoch: u64,
    /// The version given to `publish`.
    version: u64,
    /// Length of the blob.
    len: u64,
    /// [`checksum`] of the blob.
    checksum: u64,
}

/// A 64-bit checksum of `bytes` (word-wise multiply-xor; detects torn or garbled blobs, not
/// malice).
pub fn checksum(bytes: &[u8]) -> u64 {
    const K: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut h: u64 = 0xCBF2_9CE4_8422_2325 ^ (bytes.len() as u64);
    let mut chunks = bytes.chunks_exact(8);
    for c in &mut chunks {
        let mut w = [0u8; 8];
        w.copy_from_slice(c);
        h = (h ^ u64::from_le_bytes(w)).wrapping_mul(K).rotate_left(29);
    }
    let mut tail = [0u8; 8];
    let rest = chunks.remainder();
    tail[..rest.len()].copy_from_slice(rest);
    h = (h ^ u64::from_le_bytes(tail)).wrapping_mul(K);
    h ^ (h >> 32)
}

// ---------------------------------------------------------------------------------------------
// Shared setup
// ---------------------------------------------------------------------------------------------

struct Names {
    blobs: String,
    ready: String,
    join: String,
}

fn names(name: &str) -> Result<Names, WeightsError> {
    ServiceNames::new(name).map_err(|e| WeightsError::InvalidName {
        name: name.to_string(),
        reason: e.to_string(),
    })?;
    Ok(Names {
        blobs: format!("{}{name}/weights", crate::shm::SERVICE_PREFIX),
        ready: format!("{}{name}/weights-ready", crate::shm::SERVICE_PREFIX),
        join: format!("{}{name}/weights-join", crate::shm::SERVICE_PREFIX),
    })
}

fn ipc_err(name: &str, op: &'static str, e: &dyn fmt::Debug) -> WeightsError {
    WeightsError::Ipc {
        name: name.to_string(),
        op,
        detail: format!("{e:?}"),
    }
}

fn new_node(name: &str, role: &str) -> Result<Node<Ipc>, WeightsError> {
    Ok(crate::shm::new_node(name, role)?)
}

fn service_name(name: &str, service: &str) -> Result<ServiceName, WeightsError> {
    Ok(crate::shm::service_name(name, service)?)
}

fn max_nodes() -> usize {
    MAX_SUBSCRIBERS + MAX_PUBLISHERS + 2
}

/// THE place where the blob service's QoS is set (see the module docs).
fn blob_service(node: &Node<Ipc>, name: &str) -> Result<BlobFactory, WeightsError> {
    let n = names(name)?;
    node.service_builder(&service_name(name, &n.blobs)?)
        .publish_subscribe::<[u8]>()
        .user_header::<WeightHeader>()
        .enable_safe_overflow(true)
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
        .max_publishers(MAX_PUBLISHERS)
        .max_subscribers(MAX_SUBSCRIBERS)
        .max_nodes(max_nodes())
        .open_or_create()
        .map_err(|e| blob_open_error(name, e))
}

#[derive(Debug, Clone, Copy)]
enum Wake {
    /// Publisher notifies, subscribers listen.
    Ready,
    /// Subscribers notify, the publisher listens.
    Join,
}

/// THE place where the event services' QoS is set.
fn event_service(node: &Node<Ipc>, name: &str, wake: Wake) -> Result<EventFactory, WeightsError> {
    let n = names(name)?;
    let (service, listeners, notifiers) = match wake {
        Wake::Ready => (n.ready, MAX_SUBSCRIBERS, MAX_PUBLISHERS + 1),
        Wake::Join => (n.join, MAX_PUBLISHERS + 1, MAX_SUBSCRIBERS),
    };
    node.service_builder(&service_name(name, &service)?)
        .event()
        .max_listeners(listeners)
        .max_notifiers(notifiers)
        .max_nodes(max_nodes())
        .event_id_max_value(EVENT_ID_MAX)
        .disable_deadline()
        .disable_notifier_created_event()
        .disable_notifier_dropped_event()
        .disable_notifier_dead_event()
        .open_or_create()
        .map_err(|e| event_open_error(name, e))
}

fn blob_open_error(name: &str, e: PublishSubscribeOpenOrCreateError) -> WeightsError {
    use PublishSubscribeOpenError as E;
    let detail = format!("{e:?}");
    let name = name.to_string();
    match e {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            E::ExceedsMaxNumberOfNodes | E::DoesNotSupportRequestedAmountOfNodes,
        ) => WeightsError::Capacity { name, detail },
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(
            E::IncompatibleTypes
            | E::IncompatibleMessagingPattern
            | E::IncompatibleAttributes
            | E::DoesNotSupportRequestedMinBufferSize
            | E::DoesNotSupportRequestedMinHistorySize
            | E::DoesNotSupportRequestedMinSubscriberBorrowedSamples
            | E::DoesNotSupportRequestedAmountOfPublishers
            | E::DoesNotSupportRequestedAmountOfSubscribers
            | E::IncompatibleOverflowBehavior,
        ) => WeightsError::Incompatible { name, detail },
        _ => WeightsError::Ipc {
            name,
            op: "opening the weights service",
            detail,
        },
    }
}

fn event_open_error(name: &str, e: EventOpenOrCreateError) -> WeightsError {
    crate::shm::event_open_error(name, e).into()
}

// ---------------------------------------------------------------------------------------------
// Publisher
// ---------------------------------------------------------------------------------------------

/// Ports shared between [`WeightPublisher`] and its background thread. Fields drop in
/// declaration order: ports before services before the node.
struct PubShared {
    publisher: BlobPublisher,
    ready: Notifier<Ipc>,
    _blobs: BlobFactory,
    _ready: EventFactory,
    node: Node<Ipc>,
}

/// The learner's end: publishes versioned blobs. One per name and host.
pub struct WeightPublisher {
    name: String,
    epoch: u64,
    last_version: Option<u64>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    shared: Arc<PubShared>,
}

impl fmt::Debug for WeightPublisher {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("WeightPublisher")
            .field("name", &self.name)
            .field("epoch", &self.epoch)
            .field("last_version", &self.last_version)
            .finish_non_exhaustive()
    }
}

impl WeightPublisher {
    /// Creates (or opens) the services of broadcast `name` and its publisher port, after
    /// cleaning up a killed predecessor. Starts a background thread that serves late joiners
    /// and cleans up dead nodes.
    pub fn bind(name: &str) -> Result<Self, WeightsError> {
        names(name)?;
        let node = new_node(name, "maxent-weights-publisher")?;
        node.blocking_cleanup_dead_nodes(Duration::from_millis(500));
        let blobs = blob_service(&node, name)?;
        let ready_service = event_service(&node, name, Wake::Ready)?;
        let join_service = event_service(&node, name, Wake::Join)?;
        let join = join_service
            .listener_builder()
            .create()
            .map_err(|e| ipc_err(name, "creating the join listener", &e))?;
        let ready = ready_service
            .notifier_builder()
            .create()
            .map_err(|e| ipc_err(name, "creating the ready notifier", &e))?;
        let publisher = Self::create_port(&node, &blobs, name)?;
        let epoch = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(1);
        let shared = Arc::new(PubShared {
            publisher,
            ready,
            _blobs: blobs,
            _ready: ready_service,
            node,
        });
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let shared = Arc::clone(&shared);
            let stop = Arc::clone(&stop);
            let owned = name.to_string();
            std::thread::Builder::new()
                .name("weights-pub".into())
                .spawn(move || housekeeping(&owned, &shared, join, join_service, &stop))
                .map_err(|e| ipc_err(name, "spawning the publisher thread", &e))?
        };
        Ok(Self {
            name: name.to_string(),
            epoch,
            last_version: None,
            stop,
            thread: Some(thread),
            shared,
        })
    }

    fn create_port(
        node: &Node<Ipc>,
        blobs: &BlobFactory,
        name: &str,
    ) -> Result<BlobPublisher, WeightsError> {
        use iceoryx2::port::publisher::PublisherCreateError;
        let mut attempt = 0;
        loop {
            let created = blobs
                .publisher_builder()
                .initial_max_slice_len(INITIAL_SLICE_LEN)
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .max_loaned_samples(1)
                .backpressure_strategy(BackpressureStrategy::DiscardData)
                .create();
            match created {
                Ok(p) => return Ok(p),
                Err(PublisherCreateError::ExceedsMaxSupportedPublishers) if attempt < 3 => {
                    attempt += 1;
                    node.blocking_cleanup_dead_nodes(Duration::from_millis(200));
                }
                Err(PublisherCreateError::ExceedsMaxSupportedPublishers) => {
                    return Err(WeightsError::Capacity {
                        name: name.to_string(),
                        detail: "two live publishers already".into(),
                    })
                }
                Err(e) => return Err(ipc_err(name, "creating the publisher port", &e)),
            }
        }
    }

    /// The broadcast name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Publishes `bytes` as `version` (which must exceed the previous version of this
    /// publisher) and wakes the subscribers. Never blocks on subscribers.
    pub fn publish(&mut self, version: u64, bytes: &[u8]) -> Result<(), WeightsError> {
        if bytes.len() > MAX_BLOB_LEN {
            return Err(WeightsError::TooLarge {
                len: bytes.len(),
                max: MAX_BLOB_LEN,
            });
        }
        if let Some(last) = self.last_version {
            if version <= last {
                return Err(WeightsError::VersionNotIncreasing { version, last });
            }
        }
        let mut sample = self
            .shared
            .publisher
            .loan_slice_uninit(bytes.len())
            .map_err(|e| ipc_err(&self.name, "loaning a sample", &e))?;
        *sample.user_header_mut() = WeightHeader {
            epoch: self.epoch,
            version,
            len: bytes.len() as u64,
            checksum: checksum(bytes),
        };
        sample
            .write_from_slice(bytes)
            .send()
            .map_err(|e| ipc_err(&self.name, "sending a sample", &e))?;
        self.last_version = Some(version);
        self.shared
            .ready
            .notify()
            .map_err(|e| ipc_err(&self.name, "waking the subscribers", &e))?;
        Ok(())
    }
}

impl Drop for WeightPublisher {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The publisher's background thread: delivers history to new subscribers (woken by their
/// join event, or once per [`TICK`]) and cleans up dead nodes once per [`CLEANUP_PERIOD`].
fn housekeeping(
    name: &str,
    shared: &PubShared,
    join: Listener<Ipc>,
    _join_service: EventFactory,
    stop: &AtomicBool,
) {
    let mut next_cleanup = Instant::now() + CLEANUP_PERIOD;
    while !stop.load(Ordering::Relaxed) {
        let mut joined = false;
        match join.timed_wait(|_| joined = true, TICK) {
            Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
            Err(e) => {
                tracing::warn!(name, error = ?e, "weights join listener failed");
                std::thread::sleep(TICK);
            }
        }
        if let Err(e) = shared.publisher.update_connections() {
            tracing::debug!(name, error = ?e, "weights update_connections partly failed");
        }
        if joined {
            // The newcomer got its history sample; wake it.
            let _ = shared.ready.notify();
        }
        if Instant::now() >= next_cleanup {
            shared.node.try_cleanup_dead_nodes();
            next_cleanup = Instant::now() + CLEANUP_PERIOD;
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Subscriber
// ---------------------------------------------------------------------------------------------

/// An actor's end: fetches the newest blob. Cheap to poll with [`WeightSubscriber::latest`].
pub struct WeightSubscriber {
    name: String,
    subscriber: BlobSubscriber,
    ready: Listener<Ipc>,
    _join: Notifier<Ipc>,
    _blobs: BlobFactory,
    _ready: EventFactory,
    _join_service: EventFactory,
    node: Node<Ipc>,
    /// `(epoch, version)` of the last blob returned.
    last: Option<(u64, u64)>,
    next_cleanup: Instant,
}

impl fmt::Debug for WeightSubscriber {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("WeightSubscriber")
            .field("name", &self.name)
            .field("last", &self.last)
            .finish_non_exhaustive()
    }
}

impl WeightSubscriber {
    /// Opens (or creates) the services of broadcast `name`. No publisher needs to exist yet.
    /// The current blob, if any, arrives shortly after (the publisher delivers it when it sees
    /// the join); use [`WeightSubscriber::wait_newer`] to wait for it.
    pub fn connect(name: &str) -> Result<Self, WeightsError> {
        use iceoryx2::port::notifier::NotifierCreateError;
        use iceoryx2::port::subscriber::SubscriberCreateError;
        names(name)?;
        let node = new_node(name, "maxent-weights-subscriber")?;
        let blobs = blob_service(&node, name)?;
        let ready_service = event_service(&node, name, Wake::Ready)?;
        let join_service = event_service(&node, name, Wake::Join)?;
        let full = |what: &str| WeightsError::Capacity {
            name: name.to_string(),
            detail: format!("more than {MAX_SUBSCRIBERS} {what}"),
        };
        let ready = ready_service
            .listener_builder()
            .create()
            .map_err(|e| match e {
                iceoryx2::port::listener::ListenerCreateError::ExceedsMaxSupportedListeners => {
                    full("listeners")
                }
                e => ipc_err(name, "creating the ready listener", &e),
            })?;
        let join = join_service
            .notifier_builder()
            .create()
            .map_err(|e| match e {
                NotifierCreateError::ExceedsMaxSupportedNotifiers => full("notifiers"),
                e => ipc_err(name, "creating the join notifier", &e),
            })?;
        let subscriber =
            blobs
                .subscriber_builder()
                .buffer_size(1)
                .create()
                .map_err(|e| match e {
                    SubscriberCreateError::ExceedsMaxSupportedSubscribers => full("subscribers"),
                    e => ipc_err(name, "creating the subscriber port", &e),
                })?;
        // Ask a running publisher to deliver its history (it also looks once per tick).
        let _ = join.notify();
        Ok(Self {
            name: name.to_string(),
            subscriber,
            ready,
            _join: join,
            _blobs: blobs,
            _ready: ready_service,
            _join_service: join_service,
            node,
            last: None,
            next_cleanup: Instant::now() + CLEANUP_PERIOD,
        })
    }

    /// The broadcast name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The version of the last blob returned, if any.
    pub fn last_version(&self) -> Option<u64> {
        self.last.map(|(_, v)| v)
    }

    /// Non-blocking: the newest blob not returned before, or `None`. Older pending blobs are
    /// skipped. A blob that fails its checksum is an error (the next call goes on).
    pub fn latest(&mut self) -> Result<Option<(u64, Vec<u8>)>, WeightsError> {
        let mut best: Option<((u64, u64), Vec<u8>)> = None;
        let mut corrupt = None;
        loop {
            let sample = match self.subscriber.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(e) => return Err(ipc_err(&self.name, "receiving a blob", &e)),
            };
            let h = *sample.user_header();
            let key = (h.epoch, h.version);
            let floor = best.as_ref().map(|(k, _)| *k).or(self.last);
            if floor.is_some_and(|f| key <= f) {
                continue;
            }
            let bytes: &[u8] = sample.payload();
            if h.len != bytes.len() as u64 || checksum(bytes) != h.checksum {
                corrupt = Some(format!(
                    "version {} with {} bytes (header says {}) fails its checksum",
                    h.version,
                    bytes.len(),
                    h.len
                ));
                continue;
            }
            best = Some((key, bytes.to_vec()));
        }
        match best {
            Some((key, bytes)) => {
                self.last = Some(key);
                Ok(Some((key.1, bytes)))
            }
            None => match corrupt {
                Some(detail) => Err(WeightsError::Corrupt {
                    name: self.name.clone(),
                    detail,
                }),
                None => Ok(None),
            },
        }
    }

    /// Blocks (event-based) until a blob newer than the last one returned arrives whose
    /// version exceeds `than` (or which comes from a newer publisher, see the module docs), or
    /// until `timeout` passes (`Ok(None)`).
    pub fn wait_newer(
        &mut self,
        than: u64,
        timeout: Duration,
    ) -> Result<Option<(u64, Vec<u8>)>, WeightsError> {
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
            if now >= self.next_cleanup {
                self.node.try_cleanup_dead_nodes();
                self.next_cleanup = now + CLEANUP_PERIOD;
            }
            let wait = (deadline - now).min(CLEANUP_PERIOD);
            match self.ready.timed_wait(|_| {}, wait) {
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => {}
                Err(e) => return Err(ipc_err(&self.name, "waiting for a blob", &e)),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checksum_sees_changes() {
        let a = vec![7u8; 1001];
        let mut b = a.clone();
        b[1000] = 8;
        assert_ne!(checksum(&a), checksum(&b));
        assert_ne!(checksum(&a[..1000]), checksum(&a));
    }

    #[test]
    fn handles_are_send() {
        fn send<T: Send>() {}
        send::<WeightPublisher>();
        send::<WeightSubscriber>();
    }

    #[test]
    fn a_file_source_gives_its_bytes_once_as_version_1() {
        let path = std::env::temp_dir().join(format!("maxent-ws-{}.bin", std::process::id()));
        std::fs::write(&path, b"frozen").unwrap();
        let mut s = WeightSource::connect(&format!("file://{}", path.display())).unwrap();
        assert_eq!(s.latest().unwrap(), Some((1, b"frozen".to_vec())));
        assert_eq!(s.latest().unwrap(), None);
        std::fs::remove_file(&path).unwrap();
        let e = WeightSource::connect(&format!("file://{}", path.display())).unwrap_err();
        assert!(e.to_string().contains(&path.display().to_string()), "{e}");
    }
}

/// Where new weights (a policy, or inverse RL's reward network) come from, chosen by URL:
/// `shm://NAME` (or a bare `NAME`) subscribes to an iceoryx2 broadcast on this host,
/// `http://HOST:PORT`, `https://HOST:PORT` or `unix:PATH` to a learner's gRPC `StreamWeights`, and
/// `file://PATH` reads frozen weights from a file once (version 1; nothing newer ever comes),
/// e.g. a learned reward network for reward transfer.
pub enum WeightSource {
    Shm(Box<WeightSubscriber>),
    Grpc(crate::weights_grpc::GrpcWeightSubscriber),
    File {
        path: std::path::PathBuf,
        /// The file's bytes until they are returned.
        pending: Option<Vec<u8>>,
    },
}

/// Why a [`WeightSource`] failed.
#[derive(Debug, thiserror::Error)]
pub enum WeightSourceError {
    #[error(transparent)]
    Shm(#[from] WeightsError),
    #[error(transparent)]
    Grpc(#[from] crate::weights_grpc::GrpcError),
    #[error("reading {path}: {source}")]
    File {
        path: std::path::PathBuf,
        source: std::io::Error,
    },
}

impl fmt::Debug for WeightSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Shm(s) => write!(f, "WeightSource::Shm({})", s.name()),
            Self::Grpc(g) => write!(f, "WeightSource::Grpc({})", g.url()),
            Self::File { path, .. } => write!(f, "WeightSource::File({})", path.display()),
        }
    }
}

impl WeightSource {
    /// Subscribes to the weights at `url`.
    pub fn connect(url: &str) -> Result<Self, WeightSourceError> {
        if crate::weights_grpc::is_grpc_url(url) {
            return Ok(Self::Grpc(
                crate::weights_grpc::GrpcWeightSubscriber::connect(url)?,
            ));
        }
        if let Some(path) = url.strip_prefix("file://") {
            let path = std::path::PathBuf::from(path);
            let bytes = std::fs::read(&path).map_err(|source| WeightSourceError::File {
                path: path.clone(),
                source,
            })?;
            return Ok(Self::File {
                path,
                pending: Some(bytes),
            });
        }
        let name = url.strip_prefix("shm://").unwrap_or(url);
        Ok(Self::Shm(Box::new(WeightSubscriber::connect(name)?)))
    }

    /// Newer weights than those last returned, if any (never blocks).
    pub fn latest(&mut self) -> Result<Option<(u64, Vec<u8>)>, WeightSourceError> {
        Ok(match self {
            Self::Shm(w) => w.latest()?,
            Self::Grpc(w) => w.latest()?,
            Self::File { pending, .. } => pending.take().map(|b| (1, b)),
        })
    }
}
