//! `Pendulum-v1`: swing an inverted pendulum up and hold it, as Gymnasium's `PendulumEnv`.

use super::{check_box_action, check_state_len, Env, EnvError, Step, TimeLimit};
use crate::rng::Rng;
use crate::space::Space;
use std::f64::consts::PI;

const MAX_SPEED: f64 = 8.0;
const MAX_TORQUE: f64 = 2.0;
const DT: f64 = 0.05;
const G: f64 = 10.0;
const M: f64 = 1.0;
const L: f64 = 1.0;
const MAX_STEPS: usize = 200;

/// The pendulum; state (θ, θ̇) with θ = 0 upright, observation (cos θ, sin θ, θ̇).
#[derive(Clone, Debug, Default)]
pub struct Pendulum {
    theta: f64,
    theta_dot: f64,
    limit: TimeLimit,
}

/// θ wrapped to [−π, π), as Gymnasium's `angle_normalize`.
pub fn angle_normalize(x: f64) -> f64 {
    (x + PI).rem_euclid(2.0 * PI) - PI
}

impl Pendulum {
    fn obs(&self) -> Vec<f32> {
        vec![
            self.theta.cos() as f32,
            self.theta.sin() as f32,
            self.theta_dot as f32,
        ]
    }
}

impl Env for Pendulum {
    fn id(&self) -> &'static str {
        "Pendulum-v1"
    }
    fn observation_space(&self) -> Space {
        Space::Box {
            low: vec![-1.0, -1.0, -MAX_SPEED as f32],
            high: vec![1.0, 1.0, MAX_SPEED as f32],
        }
    }
    fn action_space(&self) -> Space {
        Space::uniform_box(1, -MAX_TORQUE as f32, MAX_TORQUE as f32)
    }
    fn max_episode_steps(&self) -> usize {
        MAX_STEPS
    }
    fn state_names(&self) -> &'static str {
        "theta,theta_dot"
    }

    fn reset(&mut self, rng: &mut Rng) -> Vec<f32> {
        self.theta = rng.uniform_in(-PI, PI);
        self.theta_dot = rng.uniform_in(-1.0, 1.0);
        self.limit.start();
        self.obs()
    }

    fn reset_to(&mut self, state: &[f64]) -> Result<Vec<f32>, EnvError> {
        check_state_len(self.id(), self.state_names(), state)?;
        self.theta = state[0];
        self.theta_dot = state[1];
        self.limit.start();
        Ok(self.obs())
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        check_box_action(self.id(), 1, action)?;
        let truncated = self.limit.tick(MAX_STEPS)?;
        let u = (action[0] as f64).clamp(-MAX_TORQUE, MAX_TORQUE);
        let (th, thdot) = (self.theta, self.theta_dot);
        let cost = angle_normalize(th).powi(2) + 0.1 * thdot * thdot + 0.001 * u * u;
        let new_thdot = (thdot + (3.0 * G / (2.0 * L) * th.sin() + 3.0 / (M * L * L) * u) * DT)
            .clamp(-MAX_SPEED, MAX_SPEED);
        self.theta = th + new_thdot * DT;
        self.theta_dot = new_thdot;
        Ok(Step {
            obs: self.obs(),
            reward: -cost as f32,
            terminated: false,
            truncated,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hanging_down_at_rest_costs_pi_squared() {
        let mut p = Pendulum::default();
        p.reset_to(&[PI, 0.0]).unwrap();
        let s = p.step(&[0.0]).unwrap();
        assert!((s.reward as f64 + PI * PI).abs() < 1e-5, "{}", s.reward);
        assert!(!s.terminated && !s.truncated);
    }

    #[test]
    fn upright_at_rest_costs_only_torque() {
        let mut p = Pendulum::default();
        p.reset_to(&[0.0, 0.0]).unwrap();
        // Torque is clipped to 2: cost 0.001 * 4.
        let s = p.step(&[5.0]).unwrap();
        assert!((s.reward + 0.004).abs() < 1e-7, "{}", s.reward);
        // θ̇ = (0 + 3·2)·0.05 = 0.3, θ = 0.015.
        assert!((s.obs[2] - 0.3).abs() < 1e-6);
        assert!((s.obs[1] - (0.015f64).sin() as f32).abs() < 1e-7);
    }

    #[test]
    fn speed_is_clipped() {
        let mut p = Pendulum::default();
        p.reset_to(&[0.0, 7.99]).unwrap();
        let s = p.step(&[2.0]).unwrap();
        assert_eq!(s.obs[2], 8.0);
    }

    #[test]
    fn angle_normalize_matches_python_modulo() {
        assert!((angle_normalize(PI) + PI).abs() < 1e-12);
        assert!((angle_normalize(-PI) + PI).abs() < 1e-12);
        assert!((angle_normalize(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((angle_normalize(0.5) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn reset_distribution_is_within_bounds() {
        let mut p = Pendulum::default();
        let mut rng = Rng::seed(0);
        for _ in 0..1000 {
            let o = p.reset(&mut rng);
            assert!(o[2].abs() <= 1.0);
            assert!(p.theta.abs() <= PI);
        }
    }
}
