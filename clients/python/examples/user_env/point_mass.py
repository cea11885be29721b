"""A user's own environment, trained by maxent without maxent knowing it.

A point mass on a plane pushed toward a goal: observations (position, velocity, goal − position),
actions a force in [−1, 1]², reward −distance − 0.01·|force|², and the episode terminates when the
mass is within 0.05 of the goal (a terminal state: no bootstrap) or is cut at 200 steps
(truncation). Importing this module registers ``PointMass-v0`` with Gymnasium, so the env host
finds it by Gymnasium's ``module:EnvId`` form:

    PYTHONPATH=clients/python/examples/user_env \
        maxent train --env gym:point_mass:PointMass-v0 --steps 15000
"""

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class PointMass(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, render_mode=None):
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(6,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.render_mode = render_mode
        self.pos = self.vel = self.goal = np.zeros(2)

    def _obs(self):
        return np.concatenate([self.pos, self.vel, self.goal - self.pos]).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-1.0, 1.0, size=2)
        self.vel = np.zeros(2)
        self.goal = self.np_random.uniform(-1.0, 1.0, size=2)
        return self._obs(), {}

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self.vel = 0.9 * self.vel + 0.1 * a
        self.pos = np.clip(self.pos + 0.1 * self.vel, -2.0, 2.0)
        dist = float(np.linalg.norm(self.goal - self.pos))
        reward = -dist - 0.01 * float(a @ a)
        terminated = dist < 0.05
        return self._obs(), reward, terminated, False, {}

    def render(self):
        # 64 × 64: goal green, mass white, on black.
        img = np.zeros((64, 64, 3), dtype=np.uint8)
        for p, color in ((self.goal, (0, 200, 0)), (self.pos, (255, 255, 255))):
            x, y = (np.clip((p + 2.0) / 4.0 * 63, 0, 63)).astype(int)
            img[max(y - 1, 0):y + 2, max(x - 1, 0):x + 2] = color
        return img


gym.register(id="PointMass-v0", entry_point=PointMass, max_episode_steps=200)
