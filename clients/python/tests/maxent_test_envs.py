"""Small Gymnasium environments that test_env_host.py serves through the env host.

Imported by the host through the ``module:EnvId`` form (``maxent_test_envs:MaxentTestCountdown-v0``),
the way a user's own package is, so registering them here is all maxent needs.

- ``MaxentTestCountdown-v0``: obs ``[t, episode]``; terminates after ``3 + seed % 3`` steps (the
  length is fixed at the first seeded reset), so copies seeded 0..3 end on steps 3, 4, 5 and 3:
  two copies at once, and steps where none ends. Renders a small test pattern.
- ``MaxentTestRaising-v0``: raises RuntimeError in ``step`` for an action above 0.5, and
  ValueError in ``reset`` for seed 13.
- ``MaxentTestDictObs-v0`` / ``MaxentTestTupleAction-v0``: spaces the host must refuse.
"""

import gymnasium
import numpy as np
from gymnasium import spaces


class Countdown(gymnasium.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, render_mode=None):
        self.render_mode = render_mode
        self.observation_space = spaces.Box(0.0, 1e6, (2,), np.float32)
        self.action_space = spaces.Discrete(2)
        self.length = 3
        self.t = 0
        self.episode = -1

    def _obs(self):
        return np.array([self.t, self.episode], dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed is not None:
            self.length = 3 + seed % 3
        self.t = 0
        self.episode += 1
        return self._obs(), {}

    def step(self, action):
        self.t += 1
        return self._obs(), float(self.t), self.t >= self.length, False, {"t": self.t}

    def render(self):
        frame = np.zeros((4, 6, 3), dtype=np.uint8)
        frame[..., 0] = self.t
        frame[0, 0] = (1, 2, 3)
        return frame


class Raising(gymnasium.Env):
    def __init__(self):
        self.observation_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        if seed == 13:
            raise ValueError("unlucky seed 13")
        return np.zeros(1, np.float32), {}

    def step(self, action):
        if action[0] > 0.5:
            raise RuntimeError(f"boom: action {action[0]} is too large for this env")
        return np.zeros(1, np.float32), 0.0, False, False, {}


class BadSpaces(gymnasium.Env):
    def __init__(self, bad="observation"):
        box = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = spaces.Dict({"x": box}) if bad == "observation" else box
        self.action_space = spaces.Tuple((box, box)) if bad == "action" else box

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


def _register(env_id, entry_point, **kwargs):
    if env_id not in gymnasium.envs.registry:
        gymnasium.register(id=env_id, entry_point=entry_point, **kwargs)


_register("MaxentTestCountdown-v0", __name__ + ":Countdown")
_register("MaxentTestRaising-v0", __name__ + ":Raising")
_register("MaxentTestDictObs-v0", __name__ + ":BadSpaces", kwargs={"bad": "observation"})
_register("MaxentTestTupleAction-v0", __name__ + ":BadSpaces", kwargs={"bad": "action"})
