//! `MountainCarContinuous-v0`: drive an under-powered car up a hill, as Gymnasium's
//! `Continuous_MountainCarEnv` (state kept in f32 as Gymnasium keeps it).

use super::{check_box_action, check_state_len, Env, EnvError, Step, TimeLimit};
use crate::rng::Rng;
use crate::space::Space;

const MIN_ACTION: f32 = -1.0;
const MAX_ACTION: f32 = 1.0;
const MIN_POSITION: f32 = -1.2;
const MAX_POSITION: f32 = 0.6;
const MAX_SPEED: f32 = 0.07;
const GOAL_POSITION: f32 = 0.45;
const GOAL_VELOCITY: f32 = 0.0;
const POWER: f32 = 0.0015;
const MAX_STEPS: usize = 999;

/// The car; state (position, velocity), one action in [−1, 1].
#[derive(Clone, Debug, Default)]
pub struct MountainCarContinuous {
    position: f32,
    velocity: f32,
    limit: TimeLimit,
}

impl Env for MountainCarContinuous {
    fn id(&self) -> &'static str {
        "MountainCarContinuous-v0"
    }
    fn observation_space(&self) -> Space {
        Space::Box {
            low: vec![MIN_POSITION, -MAX_SPEED],
            high: vec![MAX_POSITION, MAX_SPEED],
        }
    }
    fn action_space(&self) -> Space {
        Space::uniform_box(1, MIN_ACTION, MAX_ACTION)
    }
    fn max_episode_steps(&self) -> usize {
        MAX_STEPS
    }
    fn state_names(&self) -> &'static str {
        "position,velocity"
    }

    fn reset(&mut self, rng: &mut Rng) -> Vec<f32> {
        self.position = rng.uniform_in(-0.6, -0.4) as f32;
        self.velocity = 0.0;
        self.limit.start();
        vec![self.position, self.velocity]
    }

    fn reset_to(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        check_state_len(self.id(), self.state_names(), state)?;
        self.position = state[0] as f32;
        self.velocity = state[1] as f32;
        self.limit.start();
        Ok(vec![self.position, self.velocity])
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        check_box_action(self.id(), 1, action)?;
        let truncated = self.limit.tick(MAX_STEPS)?;
        let force = action[0].clamp(MIN_ACTION, MAX_ACTION);
        let mut velocity =
            self.velocity + force * POWER - 0.0025 * ((3.0 * self.position as f64).cos() as f32);
        velocity = velocity.clamp(-MAX_SPEED, MAX_SPEED);
        let mut position = (self.position + velocity).clamp(MIN_POSITION, MAX_POSITION);
        if position == MIN_POSITION && velocity < 0.0 {
            velocity = 0.0;
        }
        position = position.clamp(MIN_POSITION, MAX_POSITION);
        self.position = position;
        self.velocity = velocity;
        let terminated = position >= GOAL_POSITION && velocity >= GOAL_VELOCITY;
        let mut reward = if terminated { 100.0 } else { 0.0 };
        // Gymnasium charges the action as given, before clipping.
        reward -= action[0] * action[0] * 0.1;
        Ok(Step {
            obs: vec![position, velocity],
            reward,
            terminated,
            // As Gymnasium's TimeLimit: the limit step is truncated even when it also terminates.
            truncated,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn action_cost_and_goal_bonus() {
        let mut m = MountainCarContinuous::default();
        m.reset_to(&[-0.5, 0.0]).unwrap();
        let s = m.step(&[0.5]).unwrap();
        assert!((s.reward + 0.025).abs() < 1e-7);
        assert!(!s.terminated);
        m.reset_to(&[0.44, 0.07]).unwrap();
        let s = m.step(&[1.0]).unwrap();
        assert!(s.terminated);
        assert!((s.reward - 99.9).abs() < 1e-4);
    }

    #[test]
    fn left_wall_stops_the_car() {
        let mut m = MountainCarContinuous::default();
        m.reset_to(&[-1.19, -0.05]).unwrap();
        let s = m.step(&[-1.0]).unwrap();
        assert_eq!(s.obs, vec![MIN_POSITION, 0.0]);
    }
}
