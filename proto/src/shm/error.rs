//! [`ShmError`]: everything that can go wrong on either side of the shm transport, and how
//! iceoryx2's own errors map onto it.

use std::fmt;
use std::time::Duration;

use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::request_response::{
    RequestResponseOpenError, RequestResponseOpenOrCreateError,
};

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
    /// [`ShmOptions`](super::ShmOptions) out of range.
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
    /// The existing services were created with other QoS settings (see
    /// [`ShmOptions`](super::ShmOptions)).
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
    /// Another thread is already running [`ShmServer::serve`](super::ShmServer::serve) on this
    /// server.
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

pub(super) fn ipc_err(name: &str, op: &'static str, e: &dyn fmt::Debug) -> ShmError {
    ShmError::Ipc {
        name: name.to_string(),
        op,
        detail: format!("{e:?}"),
    }
}

pub(super) fn open_error(name: &str, e: RequestResponseOpenOrCreateError) -> ShmError {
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
