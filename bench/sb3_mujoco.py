"""Stable-Baselines3 SAC on a MuJoCo env with rl-baselines3-zoo's hyperparameters.

    bench/.venv/bin/python bench/sb3_mujoco.py --env HalfCheetah-v5 --steps 100000 --seed 0

rl-zoo's SAC entry for the MuJoCo family: learning_starts 10000 and SB3's defaults for the rest
(learning_rate 3e-4, buffer 1e6, batch 256, tau 0.005, gamma 0.99, train_freq 1,
gradient_steps 1, ent_coef auto, net_arch [256, 256]); Swimmer adds gamma 0.9999. These are
maxent's embedded presets (deploy/presets/*-v5.toml). One torch thread, device cpu.

Every --eval-every env steps, and at --steps, it runs --eval-episodes deterministic episodes on a
separate env, episode i reset with seed `seed + 1_000_003 + i` (the seeds maxent's evaluation
uses), and prints one JSON line:
  {"system": "sb3", "kind": "eval", "env": .., "seed": .., "step": .., "eval_return_mean": ..,
   "eval_return_std": .., "wall_s": ..}
wall_s counts from just before the model is built and includes the evaluations, as maxent's
run time does. Progress goes to stderr.
"""

import argparse
import json
import sys
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback

EVAL_SEED_OFFSET = 1_000_003


def evaluate(model, env_id, episodes, seed):
    env = gym.make(env_id)
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + EVAL_SEED_OFFSET + i)
        done, ret = False, 0.0
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, r, term, trunc, _ = env.step(action)
            ret += float(r)
            done = term or trunc
        returns.append(ret)
    env.close()
    return float(np.mean(returns)), float(np.std(returns))


class EvalEvery(BaseCallback):
    def __init__(self, args, t0):
        super().__init__()
        self.args, self.t0, self.next = args, t0, args.eval_every

    def _on_step(self):
        if self.num_timesteps >= self.next and self.num_timesteps < self.args.steps:
            self.next += self.args.eval_every
            report(self.model, self.args, self.num_timesteps, self.t0)
        return True


def report(model, args, step, t0):
    mean, std = evaluate(model, args.env, args.eval_episodes, args.seed)
    line = {"system": "sb3", "kind": "eval", "env": args.env, "seed": args.seed, "step": step,
            "eval_return_mean": mean, "eval_return_std": std, "wall_s": time.time() - t0}
    print(json.dumps(line), flush=True)
    print(f"[sb3] {args.env} seed {args.seed} step {step}: {mean:.1f} ± {std:.1f} "
          f"({line['wall_s']:.0f} s)", file=sys.stderr, flush=True)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="HalfCheetah-v5")
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-every", type=int, default=25_000)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--learning-starts", type=int, default=10_000)
    args = p.parse_args()
    torch.set_num_threads(1)
    t0 = time.time()
    kwargs = {"gamma": 0.9999} if args.env.startswith("Swimmer") else {}
    model = SAC("MlpPolicy", gym.make(args.env), learning_starts=args.learning_starts,
                seed=args.seed, device="cpu", verbose=0, **kwargs)
    model.learn(total_timesteps=args.steps, callback=EvalEvery(args, t0))
    report(model, args, args.steps, t0)


if __name__ == "__main__":
    main()
