//! maxent-learner: the learner process and everything it is made of, the reward learner of
//! inverse RL, and the policy service.
//!
//! | module | what it holds |
//! |---|---|
//! | [`process`] | the learner process: [`process::LearnerConfig`] (every knob) and [`process::run`] (sample → relabel → update → publish → checkpoint → evaluate) |
//! | [`prefetch`] | batches sampled on a background thread, ahead of the update |
//! | [`publish`] | where weights go: shm broadcast, gRPC stream, a file |
//! | [`reward_learner`] | inverse RL's reward learner process (AIRL discriminator against replay) |
//! | [`server`] | the learner's gRPC server: `PolicyService` (spec, weights stream, `Act`), `LearnerService` |
//! | [`inference`] | `Act`'s batching engine: concurrent requests answered by one forward pass |
//! | [`eval`] | deterministic evaluation episodes, and the random baseline |
//! | [`preset`] | per-environment TOML presets (embedded) |
//! | [`run_dir`] | the run directory every training process writes |
//! | [`tensorboard`] | TensorBoard event files, written without dependencies |
//! | [`threads`] | `--parallel-critics` and `--overlap-policy`: the update's threads |
//! | [`plot`] | PNG line plots and heatmaps on plotters (text from an embedded font) |
//! | [`curve`] | the learning curve: training-episode returns and evaluations with their spread |
//! | [`gif`] | an animated-GIF writer for `maxent eval --video` |

pub mod curve;
pub mod eval;
pub mod gif;
pub mod inference;
pub mod plot;
pub mod prefetch;
pub mod preset;
pub mod process;
pub mod publish;
pub mod reward_learner;
pub mod run_dir;
pub mod server;
pub mod tensorboard;
pub mod threads;

pub use curve::LearningCurve;
pub use eval::{evaluate, evaluate_random, EvalResult, Evaluator};
pub use preset::Preset;
pub use run_dir::RunDir;
