//! Where a training process's weights go: an iceoryx2 broadcast for processes on this host, the
//! process's gRPC weight stream (its [`LearnerHandle`]) for other hosts, and optionally a file
//! that a restarted process resumes from. The learner publishes its policy this way, the reward
//! learner its reward network.

use crate::server::{LearnerHandle, ServerError};
use maxent_proto::weights::{WeightPublisher, WeightsError};
use std::path::PathBuf;

/// Why a publish failed.
#[derive(Debug, thiserror::Error)]
pub enum PublishError {
    #[error("shm weights: {0}")]
    Shm(#[from] WeightsError),
    #[error("gRPC weights: {0}")]
    Grpc(#[from] ServerError),
    #[error("writing {path}: {reason}")]
    File { path: PathBuf, reason: String },
}

/// The outlets of one stream of versioned weights.
#[derive(Default)]
pub struct Outlets {
    shm: Option<WeightPublisher>,
    grpc: Option<LearnerHandle>,
    file: Option<PathBuf>,
}

impl Outlets {
    /// Binds the shm broadcast `shm` (`NAME` or `shm://NAME`) when given; `grpc` is the
    /// process's server, `file` a copy kept on disk (written atomically).
    pub fn new(
        shm: Option<&str>,
        grpc: Option<LearnerHandle>,
        file: Option<PathBuf>,
    ) -> Result<Self, PublishError> {
        let shm = match shm {
            Some(name) => Some(WeightPublisher::bind(
                name.strip_prefix("shm://").unwrap_or(name),
            )?),
            None => None,
        };
        Ok(Self { shm, grpc, file })
    }

    /// Whether publishing goes anywhere.
    pub fn is_empty(&self) -> bool {
        self.shm.is_none() && self.grpc.is_none() && self.file.is_none()
    }

    /// The gRPC server, if there is one.
    pub fn grpc(&self) -> Option<&LearnerHandle> {
        self.grpc.as_ref()
    }

    /// Publishes `bytes` as `version` to every outlet (the file first, so a restart finds at
    /// least what subscribers saw).
    pub fn publish(&mut self, version: u64, bytes: Vec<u8>) -> Result<(), PublishError> {
        if let Some(path) = &self.file {
            maxent_core::sac::checkpoint::write_atomic(path, &bytes).map_err(|e| {
                PublishError::File {
                    path: path.clone(),
                    reason: e.to_string(),
                }
            })?;
        }
        if let Some(p) = self.shm.as_mut() {
            p.publish(version, &bytes)?;
        }
        if let Some(h) = &self.grpc {
            h.publish(version, bytes)?;
        }
        Ok(())
    }
}
