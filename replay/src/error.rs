//! The replay service's errors, and how each maps to a gRPC status (the shm transport sends the
//! same codes), so a client sees the same answer on both transports.

use std::time::Duration;

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{0}")]
    InvalidArgument(String),
    #[error("no table named {0:?}")]
    UnknownTable(String),
    #[error("{0}")]
    DeadlineExceeded(String),
    #[error("{0}")]
    ResourceExhausted(String),
    #[error("{0}")]
    FailedPrecondition(String),
    #[error("replay service is shutting down")]
    Closed,
    #[error("internal error: {0}")]
    Internal(String),
}

impl ReplayError {
    pub fn code(&self) -> tonic::Code {
        match self {
            ReplayError::InvalidArgument(_) => tonic::Code::InvalidArgument,
            ReplayError::UnknownTable(_) => tonic::Code::NotFound,
            ReplayError::DeadlineExceeded(_) => tonic::Code::DeadlineExceeded,
            ReplayError::ResourceExhausted(_) => tonic::Code::ResourceExhausted,
            ReplayError::FailedPrecondition(_) => tonic::Code::FailedPrecondition,
            ReplayError::Closed => tonic::Code::Unavailable,
            ReplayError::Internal(_) => tonic::Code::Internal,
        }
    }
}

impl From<ReplayError> for tonic::Status {
    fn from(e: ReplayError) -> Self {
        tonic::Status::new(e.code(), e.to_string())
    }
}

/// The time a call may wait: the smaller of an explicit `timeout_ms` (0 = none) and the
/// gRPC deadline the client sent (`grpc-timeout`), if any.
pub fn effective_timeout(timeout_ms: u64, grpc: Option<Duration>) -> Option<Duration> {
    let explicit = (timeout_ms > 0).then(|| Duration::from_millis(timeout_ms));
    match (explicit, grpc) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}
