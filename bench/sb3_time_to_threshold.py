"""Stable-Baselines3 SAC on Pendulum-v1: evaluation returns against wall-clock time.

Trains SB3's SAC for --steps env steps with the same hyperparameters as maxent's Pendulum-v1
preset (deploy/presets/Pendulum-v1.toml: rl-baselines3-zoo's learning rate 1e-3, every other
value SB3's default, which are also maxent's defaults):
  learning_rate 1e-3, buffer_size 1,000,000, learning_starts 100, batch_size 256, tau 0.005,
  gamma 0.99, train_freq 1, gradient_steps 1, ent_coef "auto" (learned from 1.0),
  target_entropy "auto" (-dim A), target_update_interval 1, net_arch [256, 256], no gSDE,
  one environment, device cpu, torch.set_num_threads(1).
Every --eval-every env steps (and at --steps) it runs --eval-episodes deterministic episodes
on a separate Gymnasium Pendulum-v1 (Monitor-wrapped, seeded with seed + 1,000,003 as maxent
seeds its evaluation env) and prints one JSON line:
  {"kind": "eval", "step": .., "eval_return_mean": .., "eval_return_std": .., "wall_s": ..}
wall_s counts from just before the model is constructed and includes the evaluations, as
maxent's does. With --stop-at-threshold, training stops after the first evaluation whose mean
is >= --threshold (only the first crossing is of interest).

Last line: {"kind": "summary", "startup_s": .., "import_s": .., ...}. startup_s is the time
from --launch-unix (the caller's `date +%s.%N` just before starting the interpreter) to just
before model construction: interpreter start plus imports. import_s is the imports alone.

Run with the bench venv (bench/compare_cluster.sh creates it and calls this script):
  bench/.venv/bin/python bench/sb3_time_to_threshold.py --steps 20000 --eval-every 1000
"""

import time

T_INTERPRETER = time.time()  # before the heavy imports

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402

import gymnasium as gym  # noqa: E402
import stable_baselines3  # noqa: E402
import torch  # noqa: E402
from stable_baselines3 import SAC  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402
from stable_baselines3.common.evaluation import evaluate_policy  # noqa: E402
from stable_baselines3.common.monitor import Monitor  # noqa: E402
from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: E402

T_IMPORTED = time.time()

ENV_ID = "Pendulum-v1"
EVAL_SEED_OFFSET = 1_000_003


class EvalEvery(BaseCallback):
    """Evaluates every `every` env steps and at `total`; stops once the threshold is met."""

    def __init__(self, eval_env, every, total, episodes, threshold, stop, t0):
        super().__init__()
        self.eval_env = eval_env
        self.every = every
        self.total = total
        self.episodes = episodes
        self.threshold = threshold
        self.stop = stop
        self.t0 = t0
        self.crossed = None  # (step, wall_s) of the first crossing
        self.last = None

    def _on_step(self) -> bool:
        n = self.num_timesteps
        if n % self.every != 0 and n != self.total:
            return True
        mean, std = evaluate_policy(
            self.model, self.eval_env, n_eval_episodes=self.episodes, deterministic=True
        )
        wall = time.perf_counter() - self.t0
        self.last = float(mean)
        print(
            json.dumps(
                {
                    "kind": "eval",
                    "step": n,
                    "eval_return_mean": float(mean),
                    "eval_return_std": float(std),
                    "wall_s": wall,
                }
            ),
            flush=True,
        )
        print(f"[sb3] step {n}/{self.total}  eval {mean:.1f}  {wall:.1f} s", file=sys.stderr)
        if self.crossed is None and mean >= self.threshold:
            self.crossed = (n, wall)
            if self.stop:
                return False
        return True


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--steps", type=int, default=20_000, help="env steps (default 20000)")
    p.add_argument("--eval-every", type=int, default=1000, help="env steps between evaluations")
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--threshold", type=float, default=-200.0)
    p.add_argument("--stop-at-threshold", action="store_true",
                   help="stop training at the first evaluation >= --threshold")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch.set_num_threads (default 1)")
    p.add_argument("--launch-unix", type=float, default=None,
                   help="unix time just before the interpreter was started (for startup_s)")
    a = p.parse_args()

    torch.set_num_threads(a.threads)
    eval_env = DummyVecEnv([lambda: Monitor(gym.make(ENV_ID))])
    eval_env.seed(a.seed + EVAL_SEED_OFFSET)

    t_model = time.time()
    t0 = time.perf_counter()
    model = SAC(
        "MlpPolicy",
        gym.make(ENV_ID),
        learning_rate=1e-3,
        buffer_size=1_000_000,
        learning_starts=100,
        batch_size=256,
        tau=0.005,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        ent_coef="auto",
        target_update_interval=1,
        target_entropy="auto",
        use_sde=False,
        policy_kwargs=dict(net_arch=[256, 256]),
        device="cpu",
        seed=a.seed,
        verbose=0,
    )
    cb = EvalEvery(eval_env, a.eval_every, a.steps, a.eval_episodes, a.threshold,
                   a.stop_at_threshold, t0)
    model.learn(total_timesteps=a.steps, callback=cb)
    total = time.perf_counter() - t0

    print(
        json.dumps(
            {
                "kind": "summary",
                "threshold": a.threshold,
                "crossed_step": cb.crossed[0] if cb.crossed else None,
                "crossed_wall_s": cb.crossed[1] if cb.crossed else None,
                "steps": int(model.num_timesteps),
                "last_eval_return_mean": cb.last,
                "wall_s": total,
                "startup_s": t_model - a.launch_unix if a.launch_unix is not None else None,
                "import_s": T_IMPORTED - T_INTERPRETER,
                "torch_threads": torch.get_num_threads(),
                "sb3": stable_baselines3.__version__,
                "torch": torch.__version__,
                "gymnasium": gym.__version__,
            }
        ),
        flush=True,
    )


if __name__ == "__main__":
    main()
