//! maxent-replay: the replay service — tables of transitions, samplers and (to come) the rate
//! limiter, write-ahead log and its gRPC and shared-memory servers.

pub mod table;

pub use table::{Table, TableError};
