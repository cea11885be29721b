//! maxent-actor: the actor loop — environments stepped together with batched policy inference,
//! exploration, and transitions shipped in tagged batches.

pub mod collector;
pub mod exploration;
pub mod shipper;

pub use collector::{random_action, Collector, EpisodeStat};
pub use exploration::{
    Arm, BanditReward, BanditSpec, Exploration, ExplorationError, ExplorationSpec,
    ExplorationSpecError, ScaledPolicy,
};
pub use shipper::{ShipStats, Shipper};
