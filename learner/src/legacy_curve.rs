//! The learning curve of a run: training-episode returns and deterministic-evaluation returns
//! against env steps, written as the run directory's `learning_curve.png`.

use anyhow::Result;
use std::path::Path;

/// The points of a learning-curve PNG (the writing process's part of the run).
#[derive(Clone, Debug, Default)]
pub struct LearningCurve {
    /// (env step, mean return of the recent training episodes).
    train: Vec<(f64, f64)>,
    /// (env step, mean deterministic evaluation return).
    eval: Vec<(f64, f64)>,
}

impl LearningCurve {
    /// Adds a training point: the mean return of recent episodes at env step `step`.
    pub fn push_train(&mut self, step: u64, ret: f64) {
        self.train.push((step as f64, ret));
    }

    /// Adds an evaluation point: the mean deterministic return at env step `step`.
    pub fn push_eval(&mut self, step: u64, ret: f64) {
        self.eval.push((step as f64, ret));
    }

    /// Writes the curve to `path` as a PNG titled with the env id.
    pub fn write(&self, path: &Path, env: &str) -> Result<()> {
        // A series with no points (the cluster's learner sees no training episodes) is left
        // out of the legend.
        let series: Vec<crate::legacy_plot::Series> = [
            crate::legacy_plot::Series {
                label: "episode return (mean of last 10)".into(),
                points: self.train.clone(),
            },
            crate::legacy_plot::Series {
                label: "deterministic eval return".into(),
                points: self.eval.clone(),
            },
        ]
        .into_iter()
        .filter(|s| !s.points.is_empty())
        .collect();
        crate::legacy_plot::line_plot(
            path,
            &format!("SAC on {env}"),
            "env steps",
            "return",
            &series,
        )
    }
}
