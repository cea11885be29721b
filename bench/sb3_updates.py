"""Stable-Baselines3 SAC gradient steps per second, at the shapes `maxent bench sac` uses.

Builds an SB3 SAC model for Pendulum-v1 (obs 3, action 1) with 256-256 (--hidden) actor and twin-critic
networks, fills its replay buffer with 10,000 random Pendulum transitions, runs a short warm-up,
then times `model.train(gradient_steps=STEPS, batch_size=256)` over one or more windows.
Each window's rate counts everything inside `train`: replay sampling, entropy-coefficient,
critic and actor steps, and the Polyak target update, as SB3 does them during `learn`.

Prints one JSON line:
  {"system": "sb3", "torch_threads": .., "windows_updates_per_s": [..], "updates_per_s": median, ..}

Run with the bench venv (bench/compare_sb3.sh creates it and calls this script):
  bench/.venv/bin/python bench/sb3_updates.py --threads 1 --windows 3 --steps 200
"""

import argparse
import json
import statistics
import time

import gymnasium as gym
import numpy as np
import stable_baselines3
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.logger import Logger

BATCH = 256
BUFFER_TRANSITIONS = 10_000


def fill_replay_buffer(model: SAC, n: int, seed: int) -> None:
    """Add `n` transitions of uniformly random actions in a fresh Pendulum-v1."""
    env = gym.make("Pendulum-v1")
    env.action_space.seed(seed)
    obs, _ = env.reset(seed=seed)
    for _ in range(n):
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, info = env.step(action)
        # SB3 stores actions rescaled to [-1, 1], as `learn` would.
        buffer_action = model.policy.scale_action(action)
        model.replay_buffer.add(
            obs[None],
            next_obs[None],
            buffer_action[None],
            np.array([reward], dtype=np.float32),
            np.array([terminated]),
            [info],
        )
        if terminated or truncated:
            obs, _ = env.reset()
        else:
            obs = next_obs
    env.close()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=1, help="torch.set_num_threads (default 1)")
    p.add_argument("--windows", type=int, default=1, help="timed windows (default 1)")
    p.add_argument("--steps", type=int, default=200, help="gradient steps per window (default 200)")
    p.add_argument("--warmup", type=int, default=20, help="untimed gradient steps first (default 20)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--hidden", type=int, default=256, help="width of both hidden layers (default 256)")
    a = p.parse_args()

    torch.set_num_threads(a.threads)
    model = SAC(
        "MlpPolicy",
        gym.make("Pendulum-v1"),
        batch_size=BATCH,
        buffer_size=BUFFER_TRANSITIONS,
        learning_starts=0,
        policy_kwargs=dict(net_arch=[a.hidden, a.hidden]),
        device="cpu",
        seed=a.seed,
        verbose=0,
    )
    # `train` records losses to the logger, which `learn` would normally set up; no output.
    model.set_logger(Logger(folder=None, output_formats=[]))
    fill_replay_buffer(model, BUFFER_TRANSITIONS, a.seed)

    if a.warmup > 0:
        model.train(gradient_steps=a.warmup, batch_size=BATCH)
    rates = []
    for _ in range(max(1, a.windows)):
        t = time.perf_counter()
        model.train(gradient_steps=a.steps, batch_size=BATCH)
        rates.append(a.steps / (time.perf_counter() - t))

    print(
        json.dumps(
            {
                "system": "sb3",
                "torch_threads": torch.get_num_threads(),
                "batch": BATCH,
                "hidden": a.hidden,
                "steps_per_window": a.steps,
                "windows_updates_per_s": rates,
                "updates_per_s": statistics.median(rates),
                "sb3": stable_baselines3.__version__,
                "torch": torch.__version__,
                "gymnasium": gym.__version__,
            }
        )
    )


if __name__ == "__main__":
    main()
