//! `CartPole-v1`: balance a pole on a cart with left/right pushes, as Gymnasium's `CartPoleEnv`.

use super::{check_state_len, Env, EnvError, Step, TimeLimit};
use crate::rng::Rng;
use crate::space::Space;

const GRAVITY: f64 = 9.8;
const MASS_CART: f64 = 1.0;
const MASS_POLE: f64 = 0.1;
const TOTAL_MASS: f64 = MASS_CART + MASS_POLE;
const LENGTH: f64 = 0.5; // half the pole's length
const POLE_MASS_LENGTH: f64 = MASS_POLE * LENGTH;
const FORCE_MAG: f64 = 10.0;
const TAU: f64 = 0.02;
const THETA_THRESHOLD: f64 = 12.0 * 2.0 * std::f64::consts::PI / 360.0;
const X_THRESHOLD: f64 = 2.4;
const MAX_STEPS: usize = 500;

/// The cart-pole; state (x, ẋ, θ, θ̇), actions 0 (push left) and 1 (push right).
#[derive(Clone, Debug, Default)]
pub struct CartPole {
    state: [f64; 4],
    limit: TimeLimit,
}

impl CartPole {
    fn obs(&self) -> Vec<f32> {
        self.state.iter().map(|&v| v as f32).collect()
    }
}

impl Env for CartPole {
    fn id(&self) -> &'static str {
        "CartPole-v1"
    }
    fn observation_space(&self) -> Space {
        let h = [
            (X_THRESHOLD * 2.0) as f32,
            f32::MAX,
            (THETA_THRESHOLD * 2.0) as f32,
            f32::MAX,
        ];
        Space::Box {
            low: h.iter().map(|v| -v).collect(),
            high: h.to_vec(),
        }
    }
    fn action_space(&self) -> Space {
        Space::Discrete { n: 2 }
    }
    fn max_episode_steps(&self) -> usize {
        MAX_STEPS
    }
    fn state_names(&self) -> &'static str {
        "x,x_dot,theta,theta_dot"
    }

    fn reset(&mut self, rng: &mut Rng) -> Vec<f32> {
        for v in &mut self.state {
            *v = rng.uniform_in(-0.05, 0.05);
        }
        self.limit.start();
        self.obs()
    }

    fn reset_to(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        check_state_len(self.id(), self.state_names(), state)?;
        self.state.copy_from_slice(state);
        self.limit.start();
        Ok(self.obs())
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        if !(action.len() == 1 && (action[0] == 0.0 || action[0] == 1.0)) {
            return Err(EnvError::BadAction {
                id: self.id(),
                action: action.to_vec(),
                why: "expected one value, 0 or 1".into(),
            });
        }
        let truncated = self.limit.tick(MAX_STEPS)?;
        let [x, x_dot, theta, theta_dot] = self.state;
        let force = if action[0] == 1.0 {
            FORCE_MAG
        } else {
            -FORCE_MAG
        };
        let (sin, cos) = theta.sin_cos();
        let temp = (force + POLE_MASS_LENGTH * theta_dot * theta_dot * sin) / TOTAL_MASS;
        let theta_acc = (GRAVITY * sin - cos * temp)
            / (LENGTH * (4.0 / 3.0 - MASS_POLE * cos * cos / TOTAL_MASS));
        let x_acc = temp - POLE_MASS_LENGTH * theta_acc * cos / TOTAL_MASS;
        // Gymnasium's default "euler" integrator.
        self.state = [
            x + TAU * x_dot,
            x_dot + TAU * x_acc,
            theta + TAU * theta_dot,
            theta_dot + TAU * theta_acc,
        ];
        let [x, _, theta, _] = self.state;
        let terminated = !(-X_THRESHOLD..=X_THRESHOLD).contains(&x)
            || !(-THETA_THRESHOLD..=THETA_THRESHOLD).contains(&theta);
        Ok(Step {
            obs: self.obs(),
            reward: 1.0,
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
    fn one_push_from_rest_matches_hand_computation() {
        let mut c = CartPole::default();
        c.reset_to(&[0.0, 0.0, 0.0, 0.0]).unwrap();
        let s = c.step(&[1.0]).unwrap();
        // temp = 10/1.1; θ̈ = −temp / (0.5·(4/3 − 0.1/1.1)); ẍ = temp − 0.05·θ̈/1.1.
        let temp = 10.0 / 1.1;
        let th_acc = -temp / (0.5 * (4.0 / 3.0 - 0.1 / 1.1));
        let x_acc = temp - 0.05 * th_acc / 1.1;
        assert_eq!(s.obs[0], 0.0);
        assert!((s.obs[1] as f64 - 0.02 * x_acc).abs() < 1e-6);
        assert_eq!(s.obs[2], 0.0);
        assert!((s.obs[3] as f64 - 0.02 * th_acc).abs() < 1e-6);
        assert_eq!(s.reward, 1.0);
    }

    #[test]
    fn terminates_past_the_angle_threshold() {
        let mut c = CartPole::default();
        c.reset_to(&[0.0, 0.0, 0.2, 1.0]).unwrap();
        assert!(c.step(&[0.0]).unwrap().terminated);
        c.reset_to(&[2.39, 1.0, 0.0, 0.0]).unwrap();
        assert!(c.step(&[1.0]).unwrap().terminated);
    }

    /// As Gymnasium's TimeLimit: a step that terminates on the limit step is also truncated.
    #[test]
    fn terminating_on_the_limit_step_is_also_truncated() {
        let mut c = CartPole::default();
        c.reset_to(&[0.0, 0.0, 0.2, 1.0]).unwrap();
        c.limit.elapsed = MAX_STEPS - 1;
        let s = c.step(&[0.0]).unwrap();
        assert!(s.terminated && s.truncated);
    }

    #[test]
    fn rejects_non_binary_actions() {
        let mut c = CartPole::default();
        c.reset_to(&[0.0; 4]).unwrap();
        assert!(c.step(&[0.5]).is_err());
        assert!(c.step(&[2.0]).is_err());
    }
}
