//! maxent-actor: the actor loop — environments stepped together with batched policy inference,
//! exploration, and transitions shipped in tagged batches.

pub mod collector;
pub mod shipper;

pub use collector::{random_action, Collector, EpisodeStat};
pub use shipper::{ShipStats, Shipper};
