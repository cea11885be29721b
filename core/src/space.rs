//! Observation and action spaces: a box in R^n or a finite set of actions.

use serde::{Deserialize, Serialize};

/// A space of observations or actions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Space {
    /// Vectors in R^n with per-dimension bounds (which may be infinite).
    Box { low: Vec<f32>, high: Vec<f32> },
    /// The integers 0..n.
    Discrete { n: usize },
}

impl Space {
    /// A box with the same bounds `[low, high]` on each of `dim` dimensions.
    pub fn uniform_box(dim: usize, low: f32, high: f32) -> Self {
        Space::Box {
            low: vec![low; dim],
            high: vec![high; dim],
        }
    }

    /// The number of f32 values one element of this space occupies in a batch
    /// (a discrete action is stored as one f32 holding its index).
    pub fn flat_dim(&self) -> usize {
        match self {
            Space::Box { low, .. } => low.len(),
            Space::Discrete { .. } => 1,
        }
    }

    /// Whether `x` is a valid element (finite, inside the bounds, an integer index for discrete).
    pub fn contains(&self, x: &[f32]) -> bool {
        match self {
            Space::Box { low, high } => {
                x.len() == low.len()
                    && x.iter()
                        .zip(low.iter().zip(high))
                        .all(|(v, (l, h))| v.is_finite() && v >= l && v <= h)
            }
            Space::Discrete { n } => {
                x.len() == 1 && x[0].fract() == 0.0 && x[0] >= 0.0 && (x[0] as usize) < *n
            }
        }
    }

    /// Whether this is a discrete space.
    /// A uniformly random element (a box needs finite bounds).
    pub fn sample(&self, rng: &mut crate::rng::Rng) -> Vec<f32> {
        match self {
            Space::Box { low, high } => low
                .iter()
                .zip(high)
                .map(|(&l, &h)| rng.uniform_in(l as f64, h as f64) as f32)
                .collect(),
            Space::Discrete { n } => vec![rng.below(*n) as f32],
        }
    }

    pub fn is_discrete(&self) -> bool {
        matches!(self, Space::Discrete { .. })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn contains_checks_bounds_and_integrality() {
        let b = Space::uniform_box(1, -2.0, 2.0);
        assert!(b.contains(&[1.5]));
        assert!(!b.contains(&[2.5]));
        assert!(!b.contains(&[f32::NAN]));
        assert!(!b.contains(&[0.0, 0.0]));
        let d = Space::Discrete { n: 2 };
        assert!(d.contains(&[1.0]));
        assert!(!d.contains(&[0.5]));
        assert!(!d.contains(&[2.0]));
        assert_eq!(d.flat_dim(), 1);
    }
}
