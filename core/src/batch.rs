//! Transitions and batches of transitions, as structure-of-arrays of f32.
//!
//! This is the one layout every part of maxent moves: actors build it, the replay service stores
//! and samples it, the learner turns it into tensors, and the wire carries it as little-endian
//! bytes. `terminated` and `truncated` are kept apart: a time-limit truncation must bootstrap.

use serde::{Deserialize, Serialize};

/// One transition (s, a, r, s', terminated, truncated) with where it came from.
#[derive(Clone, Debug, PartialEq)]
pub struct Transition {
    pub obs: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: f32,
    pub next_obs: Vec<f32>,
    pub terminated: bool,
    pub truncated: bool,
    pub actor_id: u32,
    pub episode_id: u64,
    pub policy_version: u64,
}

/// The dimensions of the transitions a batch or table holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct BatchSpec {
    pub obs_dim: usize,
    pub act_dim: usize,
}

/// Transitions as structure-of-arrays; row `i` of each array is transition `i`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Batch {
    pub obs_dim: usize,
    pub act_dim: usize,
    /// `len × obs_dim`, row-major.
    pub obs: Vec<f32>,
    /// `len × act_dim`, row-major (a discrete action is one f32 holding its index).
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    /// `len × obs_dim`, row-major.
    pub next_obs: Vec<f32>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    pub actor_id: Vec<u32>,
    pub episode_id: Vec<u64>,
    pub policy_version: Vec<u64>,
    /// Importance weights from a prioritized sampler (empty when uniform).
    pub weights: Vec<f32>,
}

impl Batch {
    /// An empty batch for transitions of `spec`, with room for `capacity` of them.
    pub fn with_capacity(spec: BatchSpec, capacity: usize) -> Self {
        Self {
            obs_dim: spec.obs_dim,
            act_dim: spec.act_dim,
            obs: Vec::with_capacity(capacity * spec.obs_dim),
            action: Vec::with_capacity(capacity * spec.act_dim),
            reward: Vec::with_capacity(capacity),
            next_obs: Vec::with_capacity(capacity * spec.obs_dim),
            terminated: Vec::with_capacity(capacity),
            truncated: Vec::with_capacity(capacity),
            actor_id: Vec::with_capacity(capacity),
            episode_id: Vec::with_capacity(capacity),
            policy_version: Vec::with_capacity(capacity),
            weights: Vec::new(),
        }
    }

    /// The dimensions of this batch's transitions.
    pub fn spec(&self) -> BatchSpec {
        BatchSpec {
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
        }
    }

    /// The number of transitions.
    pub fn len(&self) -> usize {
        self.reward.len()
    }

    /// Whether the batch holds no transition.
    pub fn is_empty(&self) -> bool {
        self.reward.is_empty()
    }

    /// Appends one transition; its dimensions must match the batch's.
    pub fn push(&mut self, t: &Transition) {
        assert_eq!(t.obs.len(), self.obs_dim, "obs dim");
        assert_eq!(t.next_obs.len(), self.obs_dim, "next_obs dim");
        assert_eq!(t.action.len(), self.act_dim, "action dim");
        self.obs.extend_from_slice(&t.obs);
        self.action.extend_from_slice(&t.action);
        self.reward.push(t.reward);
        self.next_obs.extend_from_slice(&t.next_obs);
        self.terminated.push(t.terminated);
        self.truncated.push(t.truncated);
        self.actor_id.push(t.actor_id);
        self.episode_id.push(t.episode_id);
        self.policy_version.push(t.policy_version);
    }

    /// Transition `i` as a struct.
    pub fn get(&self, i: usize) -> Transition {
        let (o, a) = (self.obs_dim, self.act_dim);
        Transition {
            obs: self.obs[i * o..(i + 1) * o].to_vec(),
            action: self.action[i * a..(i + 1) * a].to_vec(),
            reward: self.reward[i],
            next_obs: self.next_obs[i * o..(i + 1) * o].to_vec(),
            terminated: self.terminated[i],
            truncated: self.truncated[i],
            actor_id: self.actor_id[i],
            episode_id: self.episode_id[i],
            policy_version: self.policy_version[i],
        }
    }

    /// Removes every transition, keeping the allocation.
    pub fn clear(&mut self) {
        self.obs.clear();
        self.action.clear();
        self.reward.clear();
        self.next_obs.clear();
        self.terminated.clear();
        self.truncated.clear();
        self.actor_id.clear();
        self.episode_id.clear();
        self.policy_version.clear();
        self.weights.clear();
    }

    /// Checks that the arrays agree in length with each other and with the dimensions.
    pub fn validate(&self) -> Result<(), crate::Invalid> {
        self.validate_problems().map_err(crate::Invalid)
    }

    fn validate_problems(&self) -> Result<(), String> {
        let n = self.reward.len();
        let checks = [
            ("obs", self.obs.len(), n * self.obs_dim),
            ("action", self.action.len(), n * self.act_dim),
            ("next_obs", self.next_obs.len(), n * self.obs_dim),
            ("terminated", self.terminated.len(), n),
            ("truncated", self.truncated.len(), n),
            ("actor_id", self.actor_id.len(), n),
            ("episode_id", self.episode_id.len(), n),
            ("policy_version", self.policy_version.len(), n),
        ];
        for (name, got, want) in checks {
            if got != want {
                return Err(format!(
                    "{name} has {got} values, expected {want} for {n} transitions"
                ));
            }
        }
        if !(self.weights.is_empty() || self.weights.len() == n) {
            return Err(format!(
                "weights has {} values, expected 0 or {n} for {n} transitions",
                self.weights.len()
            ));
        }
        if self.weights.iter().any(|w| !(w.is_finite() && *w >= 0.0)) {
            return Err("importance weights must be finite and >= 0".into());
        }
        if !(all_finite(&self.obs)
            && all_finite(&self.action)
            && all_finite(&self.reward)
            && all_finite(&self.next_obs))
        {
            return Err("batch holds NaN or infinite values".into());
        }
        Ok(())
    }
}

/// Whether every value is finite. Branch-free within each chunk (a value is not finite when its
/// exponent bits are all ones) so that it vectorizes: inserts check every value they store.
pub fn all_finite(xs: &[f32]) -> bool {
    const EXP: u32 = 0x7f80_0000;
    xs.chunks(256).all(|c| {
        c.iter()
            .fold(0u32, |bad, x| bad | u32::from(x.to_bits() & EXP == EXP))
            == 0
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(i: usize) -> Transition {
        Transition {
            obs: vec![i as f32, 1.0],
            action: vec![0.5],
            reward: -(i as f32),
            next_obs: vec![i as f32 + 1.0, 1.0],
            terminated: i.is_multiple_of(2),
            truncated: i.is_multiple_of(3),
            actor_id: 1,
            episode_id: 7,
            policy_version: 3,
        }
    }

    #[test]
    fn push_get_roundtrip_and_validate() {
        let mut b = Batch::with_capacity(
            BatchSpec {
                obs_dim: 2,
                act_dim: 1,
            },
            4,
        );
        for i in 0..4 {
            b.push(&t(i));
        }
        assert_eq!(b.len(), 4);
        assert_eq!(b.get(3), t(3));
        assert!(b.validate().is_ok());
        b.reward[1] = f32::NAN;
        assert!(b.validate().is_err());
        b.reward[1] = 0.0;
        b.obs.pop();
        assert!(b.validate().unwrap_err().0.contains("obs"));
    }

    #[test]
    fn all_finite_finds_every_kind_of_non_finite_value_anywhere() {
        let mut xs: Vec<f32> = (0..1000).map(|i| i as f32 * 1e30 - 3e32).collect();
        xs.push(f32::MAX);
        xs.push(f32::MIN_POSITIVE / 2.0); // subnormal: finite
        assert!(all_finite(&xs));
        assert!(all_finite(&[]));
        for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, -f32::NAN] {
            for at in [0, 255, 256, 511, 1001] {
                let mut ys = xs.clone();
                ys[at] = bad;
                assert!(!all_finite(&ys), "{bad} at {at}");
            }
        }
    }
}
