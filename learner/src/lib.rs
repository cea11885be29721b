//! maxent-learner: what the learner process does besides the SAC update itself — evaluation,
//! presets, run directories, PNG plots and the learning curve; (to come) batch prefetching,
//! weight publishing and PolicyService.

pub mod curve;
pub mod eval;
pub mod inference;
pub mod plot;
pub mod preset;
pub mod run_dir;
pub mod server;
pub mod tensorboard;

pub use curve::LearningCurve;
pub use eval::{evaluate, evaluate_random, EvalResult};
pub use preset::Preset;
pub use run_dir::RunDir;
