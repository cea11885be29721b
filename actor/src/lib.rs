//! maxent-actor: the actor process — environments stepped together with batched policy
//! inference, exploration, and transitions shipped to replay in tagged batches.
//!
//! | module | what it holds |
//! |---|---|
//! | [`process`] | the actor process: [`process::ActorConfig`] (every knob) and [`process::run`] |
//! | [`collector`] | K environments stepped in lockstep with one batched policy call; tagged transitions |
//! | [`exploration`] | per-actor exploration: ε schedules, Ape-X ε, a bandit meta-controller over arms, colored noise |
//! | [`shipper`] | a bounded queue with backoff in front of the replay client (nothing dropped) |

pub mod collector;
pub mod exploration;
pub mod process;
pub mod shipper;

pub use collector::{random_action, Collector, EpisodeStat};
pub use exploration::check_space as check_exploration_space;
pub use exploration::{
    Arm, BanditReward, BanditSpec, Exploration, ExplorationError, ExplorationSpec,
    ExplorationSpecError, ScaledPolicy,
};
pub use process::{ActorConfig, ActorId};
pub use shipper::{ShipStats, Shipper};
