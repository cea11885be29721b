//! The environment interface and the built-in environments, named by their Gymnasium ids.
//!
//! Each built-in environment follows Gymnasium's dynamics, constants, rewards, reset
//! distribution and time limit, so its results compare with Gymnasium's. `step` returns the
//! reward with `terminated` (a terminal state: no bootstrap) and `truncated` (the time limit:
//! bootstrap) separately.

mod cartpole;
mod mountain_car;
mod pendulum;
mod vector;

pub use cartpole::CartPole;
pub use mountain_car::MountainCarContinuous;
pub use pendulum::Pendulum;
pub use vector::{Frame, Local, VecEnv, VecStep};

use crate::rng::Rng;
use crate::space::Space;

/// The result of one environment step.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    pub obs: Vec<f32>,
    pub reward: f32,
    /// The episode reached a terminal state (the value of `obs` is zero).
    pub terminated: bool,
    /// The episode was cut by the time limit (the value of `obs` is not zero).
    pub truncated: bool,
}

/// Errors from building or driving an environment.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EnvError {
    #[error(
        "unknown environment id {0:?} (built in: {known}; any Gymnasium id as gym:ID, or \
         grpc://HOST:PORT/ID for an env host)",
        known = KNOWN_ENVS.join(", ")
    )]
    UnknownId(String),
    #[error("{id} state has {expected} values ({names}), got {got}")]
    StateLen {
        id: &'static str,
        expected: usize,
        names: &'static str,
        got: usize,
    },
    #[error("invalid action {action:?} for {id}: {why}")]
    BadAction {
        id: &'static str,
        action: Vec<f32>,
        why: String,
    },
    #[error("step called before reset")]
    NotReset,
    #[error("a vector environment needs at least one copy")]
    NoCopies,
    #[error("{got} {what} for the batch, expected {expected}")]
    BatchLen {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    /// An environment served elsewhere failed: its host refused the call, or went away.
    #[error("{message}")]
    Remote {
        message: String,
        /// The host went away or did not answer: reconnecting (a `reset`) may help.
        transient: bool,
    },
}

impl EnvError {
    /// Whether a `reset` may bring the environment back (see [`VecEnv`]).
    pub fn is_transient(&self) -> bool {
        matches!(
            self,
            Self::Remote {
                transient: true,
                ..
            }
        )
    }
}

/// An environment: reset to a start state, then step with actions until terminated or truncated.
pub trait Env: Send {
    /// The Gymnasium id, e.g. `Pendulum-v1`.
    fn id(&self) -> &'static str;
    fn observation_space(&self) -> Space;
    fn action_space(&self) -> Space;
    /// The time limit in steps (Gymnasium's `max_episode_steps`).
    fn max_episode_steps(&self) -> usize;
    /// Starts an episode from the reset distribution, drawing from `rng`.
    fn reset(&mut self, rng: &mut Rng) -> Vec<f32>;
    /// Starts an episode from a given physical state (see [`Env::state_names`]).
    fn reset_to(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError>;
    /// The names of the physical state's components, comma-separated.
    fn state_names(&self) -> &'static str;
    /// Advances one step. A discrete action is one f32 holding its index.
    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError>;
}

/// The ids of the built-in environments.
pub const KNOWN_ENVS: &[&str] = &["Pendulum-v1", "MountainCarContinuous-v0", "CartPole-v1"];

/// Builds a built-in environment by its Gymnasium id.
pub fn make(id: &str) -> Result<Box<dyn Env>, EnvError> {
    match id {
        "Pendulum-v1" => Ok(Box::new(Pendulum::default())),
        "MountainCarContinuous-v0" => Ok(Box::new(MountainCarContinuous::default())),
        "CartPole-v1" => Ok(Box::new(CartPole::default())),
        other => Err(EnvError::UnknownId(other.to_string())),
    }
}

/// Counts steps and reports truncation at the time limit; shared by the built-in envs.
#[derive(Clone, Debug, Default)]
pub(crate) struct TimeLimit {
    pub(crate) elapsed: usize,
    pub(crate) started: bool,
}

impl TimeLimit {
    pub(crate) fn start(&mut self) {
        self.elapsed = 0;
        self.started = true;
    }

    /// Records a step; true when it reaches `max` steps.
    pub(crate) fn tick(&mut self, max: usize) -> Result<bool, EnvError> {
        if !self.started {
            return Err(EnvError::NotReset);
        }
        self.elapsed += 1;
        Ok(self.elapsed >= max)
    }
}

/// Checks a state vector's length for [`Env::reset_to`].
pub(crate) fn check_state_len(
    id: &'static str,
    names: &'static str,
    state: &[f64],
) -> Result<(), EnvError> {
    let expected = names.split(',').count();
    if state.len() != expected {
        return Err(EnvError::StateLen {
            id,
            expected,
            names,
            got: state.len(),
        });
    }
    Ok(())
}

/// Checks a continuous action's length and finiteness.
pub(crate) fn check_box_action(
    id: &'static str,
    dim: usize,
    action: &[f32],
) -> Result<(), EnvError> {
    if action.len() != dim {
        return Err(EnvError::BadAction {
            id,
            action: action.to_vec(),
            why: format!("expected {dim} values"),
        });
    }
    if action.iter().any(|a| !a.is_finite()) {
        return Err(EnvError::BadAction {
            id,
            action: action.to_vec(),
            why: "not finite".into(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn make_knows_every_listed_id_and_rejects_others() {
        for id in KNOWN_ENVS {
            assert_eq!(make(id).unwrap().id(), *id);
        }
        let err = make("Pendulum-v0").err().unwrap();
        assert!(err.to_string().contains("Pendulum-v1"));
    }

    #[test]
    fn step_before_reset_is_an_error() {
        for id in KNOWN_ENVS {
            let mut e = make(id).unwrap();
            assert_eq!(e.step(&[0.0]).unwrap_err(), EnvError::NotReset);
        }
    }

    #[test]
    fn every_env_truncates_at_its_time_limit() {
        let mut rng = Rng::seed(0);
        for id in KNOWN_ENVS {
            let mut e = make(id).unwrap();
            e.reset(&mut rng);
            let max = e.max_episode_steps();
            let mut n = 0;
            loop {
                // Action 0 never ends an episode early in any of these from a start state near rest
                // except CartPole, which falls: restart it until it reaches the limit or terminates.
                let s = e.step(&[0.0]).unwrap();
                n += 1;
                if s.terminated {
                    break;
                }
                if s.truncated {
                    assert_eq!(n, max, "{id}");
                    break;
                }
                assert!(n < max, "{id} ran past its limit");
            }
        }
    }
}
