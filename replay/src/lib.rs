//! maxent-replay: the replay service — tables of transitions, samplers, the rate limiter, the
//! write-ahead log and snapshots, and its gRPC and shared-memory servers.
//!
//! | module | what it holds |
//! |---|---|
//! | [`process`] | the replay process: [`process::ReplayProcessConfig`] (every knob) and [`process::run`] |
//! | [`server`] | the servers of the process: gRPC, shm, metrics, periodic snapshots, clean shutdown |
//! | [`service`] | [`service::Replay`]: the service without a transport (tables, log, snapshots) |
//! | [`grpc`], [`shm_server`] | its two faces: `maxent.v1.ReplayService` and the iceoryx2 request-response server |
//! | [`table`] | a table: FIFO ring of transitions with keys, sampled by a [`sampler`] |
//! | [`sampler`] | uniform, FIFO and prioritized (sum-tree) selection |
//! | [`limiter`] | the rate limiter: min size, samples per insert with an error buffer, deadlines |
//! | [`producers`] | exactly-once inserts: per-producer epochs and batch numbers |
//! | [`episodes`] | training-episode returns and insert-time policy lag seen in the inserts |
//! | [`wal`] | the write-ahead log: format, recovery, the group-commit writer |
//! | [`snapshot`] | background, atomic snapshots with fallback to the previous one |
//! | [`codec`] | the batch codec the log and the snapshots share |
//! | [`config`] | tables and limits as TOML |
//! | [`error`] | the service's errors and their gRPC codes |

pub mod codec;
pub mod config;
pub mod episodes;
pub mod error;
pub mod grpc;
pub mod limiter;
pub mod process;
pub mod producers;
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
