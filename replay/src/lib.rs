//! maxent-replay: the replay service — tables of transitions, samplers, the rate limiter, the
//! write-ahead log and snapshots, and its gRPC and shared-memory servers.

pub mod codec;
pub mod config;
pub mod episodes;
pub mod error;
pub mod grpc;
pub mod limiter;
pub mod process;
pub mod sampler;
pub mod server;
pub mod service;
pub mod shm_server;
pub mod snapshot;
pub mod table;
pub mod wal;

#[cfg(test)]
mod testing;

pub use table::{Table, TableError};
