//! The learning curve of a run: the returns of training episodes and of deterministic
//! evaluations against env steps, written as the run directory's `learning_curve.png`.
//!
//! ```no_run
//! use maxent_learner::curve::LearningCurve;
//! # fn main() -> Result<(), maxent_learner::plot::PlotError> {
//! let mut curve = LearningCurve::default();
//! curve.push_train(1_000, -1_250.0); // mean return of the recent training episodes
//! curve.push_eval(5_000, -900.0, 120.0); // mean and std over the evaluation episodes
//! curve.write("runs/x/learning_curve.png".as_ref(), "Pendulum-v1")?;
//! # Ok(())
//! # }
//! ```
//!
//! The training returns are a line; the evaluations are points with ±1 std error bars joined by
//! a line, or a line with a ±1 std band once there are more than [`MAX_ERROR_BARS`] of them
//! (bars that close together would be a smear). Training is always drawn in `PALETTE[0]`
//! (blue) and evaluation in `PALETTE[1]` (orange). The title is `SAC on ENV`. A kind of point that
//! was never pushed (a cluster learner sees no training episodes) is left out of the plot and
//! its legend.

use std::path::Path;

use crate::plot::{line_plot, plus_minus, PlotError, Series, PALETTE};

/// Evaluations are drawn with error bars up to this many points, with a band beyond.
pub const MAX_ERROR_BARS: usize = 40;

/// The points of a learning curve.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LearningCurve {
    /// (env step, mean return of the recent training episodes).
    train: Vec<(f64, f64)>,
    /// (env step, mean evaluation return, its standard deviation over the episodes).
    eval: Vec<(f64, f64, f64)>,
}

impl LearningCurve {
    /// Adds a training point: the mean return of the recent episodes at env step `step`.
    pub fn push_train(&mut self, step: u64, mean_return: f64) {
        self.train.push((step as f64, mean_return));
    }

    /// Adds an evaluation point at env step `step`: the mean deterministic return over the
    /// evaluation episodes and its standard deviation (drawn as ±1 std).
    pub fn push_eval(&mut self, step: u64, mean: f64, std: f64) {
        self.eval.push((step as f64, mean, std));
    }

    /// The training points, (env step, mean return).
    pub fn train(&self) -> &[(f64, f64)] {
        &self.train
    }

    /// The evaluation points, (env step, mean return, std).
    pub fn eval(&self) -> &[(f64, f64, f64)] {
        &self.eval
    }

    /// No point pushed yet.
    pub fn is_empty(&self) -> bool {
        self.train.is_empty() && self.eval.is_empty()
    }

    /// The plot's series: the training line, then the evaluations (each only when it has
    /// points).
    pub fn series(&self) -> Vec<Series> {
        let mut series = Vec::new();
        if !self.train.is_empty() {
            series.push(
                Series::new("training episode return (recent mean)", self.train.clone())
                    .colour(PALETTE[0]),
            );
        }
        if !self.eval.is_empty() {
            let mean: Vec<(f64, f64)> = self.eval.iter().map(|&(x, m, _)| (x, m)).collect();
            let std: Vec<f64> = self.eval.iter().map(|&(_, _, s)| s).collect();
            let bounds = plus_minus(&mean, &std);
            let s = Series::new("deterministic eval return (mean ± std)", mean).colour(PALETTE[1]);
            series.push(if self.eval.len() <= MAX_ERROR_BARS {
                s.line_markers().error_bars(bounds)
            } else {
                s.band(bounds)
            });
        }
        series
    }

    /// Writes the curve to `path` as a 1000×640 PNG titled `SAC on {env_id}` (parent
    /// directories are created).
    pub fn write(&self, path: &Path, env_id: &str) -> Result<(), PlotError> {
        line_plot(
            path,
            &format!("SAC on {env_id}"),
            "env steps",
            "return",
            &self.series(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plot::tests::{assert_drawn, count, decode, keep_sample, temp_dir};
    use crate::plot::PALETTE;

    /// A Pendulum-like run: returns rising from about −1400 to −150.
    fn pendulum(evals: usize, every: u64) -> LearningCurve {
        let mut c = LearningCurve::default();
        let level = |s: f64| -1400.0 + 1250.0 * (1.0 - (-s / 12_000.0).exp());
        for i in 1..=evals as u64 * every / 200 {
            let s = i * 200;
            let wiggle = 90.0 * ((s as f64) / 1_700.0).sin() * (-(s as f64) / 30_000.0).exp();
            c.push_train(s, level(s as f64) - 60.0 + wiggle);
        }
        for i in 0..=evals as u64 {
            let s = i * every;
            let std = 350.0 * (-(s as f64) / 15_000.0).exp() + 30.0;
            c.push_eval(s, level(s as f64), std);
        }
        c
    }

    #[test]
    fn learning_curve_with_error_bars() {
        let dir = temp_dir("curve");
        let path = dir.join("learning_curve.png");
        let c = pendulum(10, 5_000);
        assert!(c.eval().len() <= MAX_ERROR_BARS);
        assert!(matches!(
            c.series()[1].spread,
            Some(crate::plot::Spread::ErrorBars(_))
        ));
        c.write(&path, "Pendulum-v1").unwrap();
        let (w, h, rgb) = decode(&path);
        assert_eq!((w, h), (1000, 640));
        assert_drawn(&rgb);
        assert!(count(&rgb, PALETTE[0]) > 500, "training line missing");
        assert!(count(&rgb, PALETTE[1]) > 500, "eval points missing");
        keep_sample(&path);
    }

    #[test]
    fn many_evaluations_become_a_band() {
        let dir = temp_dir("curve-band");
        let path = dir.join("learning_curve_band.png");
        let c = pendulum(100, 1_000);
        assert!(matches!(
            c.series()[1].spread,
            Some(crate::plot::Spread::Band(_))
        ));
        c.write(&path, "Pendulum-v1").unwrap();
        let (w, h, rgb) = decode(&path);
        assert_eq!((w, h), (1000, 640));
        assert_drawn(&rgb);
        keep_sample(&path);
    }

    #[test]
    fn eval_only_and_empty_curves() {
        let dir = temp_dir("curve-eval");
        let mut c = LearningCurve::default();
        assert!(c.is_empty());
        c.write(&dir.join("empty.png"), "HalfCheetah-v4").unwrap();
        for i in 0..5u64 {
            c.push_eval(i * 20_000, 1000.0 * i as f64, 100.0);
        }
        assert_eq!(c.series().len(), 1);
        let path = dir.join("learning_curve_eval_only.png");
        c.write(&path, "HalfCheetah-v4").unwrap();
        let (_, _, rgb) = decode(&path);
        assert_drawn(&rgb);
        assert_eq!(count(&rgb, PALETTE[0]), 0, "no training line");
        assert!(count(&rgb, PALETTE[1]) > 200, "eval keeps its colour");
        keep_sample(&path);
    }
}
