#!/usr/bin/env python3
"""Runs Gymnasium's own Pendulum-v1 with actions from a maxent PolicyService and prints the mean
return as one JSON line: {"episodes", "mean_return", "std_return", ...}.

    maxent train --env Pendulum-v1 --steps 4000 --seed 0 --out runs/p --json
    maxent serve --checkpoint runs/p --listen 127.0.0.1:50061 &
    python examples/pendulum_rollout.py --addr http://127.0.0.1:50061 --seed 0

Start states (--starts):
  maxent     (default) each episode starts where `maxent train --seed SEED`'s in-process
             evaluation started its episode of the same index (maxent's RNG mirrored in
             maxent_client.rng; the state is written to env.unwrapped.state after Gymnasium's
             reset), so the two mean returns compare like for like.
  gymnasium  Gymnasium's own reset distribution, env.reset(seed=SEED + i): the same
             distribution (θ ~ U[-π, π], θ̇ ~ U[-1, 1]), other draws.

The policy acts deterministically (its mode) unless --stochastic. std_return is the population
standard deviation, as maxent's evaluation reports it.
"""

import argparse
import json
import math
import sys

import _path  # noqa: F401  (the package from this checkout)
import gymnasium as gym
import numpy as np

from maxent_client import PolicyClient, maxent_eval_starts


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--addr", default="http://127.0.0.1:50061", help="PolicyService endpoint")
    p.add_argument("--episodes", type=int, default=10)
    p.add_argument("--seed", type=int, default=0, help="the --seed the checkpoint was trained with")
    p.add_argument("--starts", choices=["maxent", "gymnasium"], default="maxent")
    p.add_argument("--stochastic", action="store_true", help="sample actions instead of the mode")
    p.add_argument("--env", default="Pendulum-v1", help="Gymnasium id (must be the policy's env)")
    a = p.parse_args(argv)

    with PolicyClient(a.addr) as pi:
        spec = pi.spec()
        if spec.env_id and spec.env_id != a.env:
            print(f"error: the policy at {a.addr} acts in {spec.env_id}, not {a.env}", file=sys.stderr)
            return 2
        env = gym.make(a.env)
        starts = maxent_eval_starts(a.env, a.seed, a.episodes) if a.starts == "maxent" else None
        returns, steps, version = [], 0, spec.policy_version
        for i in range(a.episodes):
            obs, _ = env.reset(seed=a.seed + i)
            if starts is not None:
                env.unwrapped.state = np.array(starts[i], dtype=np.float64)
                obs = env.unwrapped._get_obs()
            ret, done = 0.0, False
            while not done:
                r = pi.act(np.asarray(obs, dtype=np.float32)[None, :], deterministic=not a.stochastic)
                version = r.policy_version
                obs, reward, terminated, truncated, _ = env.step(r.actions[0])
                ret += float(reward)
                steps += 1
                done = terminated or truncated
            returns.append(ret)
        env.close()

    mean = sum(returns) / len(returns)
    std = math.sqrt(sum((x - mean) ** 2 for x in returns) / len(returns))
    print(json.dumps({
        "episodes": len(returns),
        "mean_return": mean,
        "std_return": std,
        "returns": returns,
        "env": a.env,
        "starts": a.starts,
        "seed": a.seed,
        "deterministic": not a.stochastic,
        "steps": steps,
        "policy_version": version,
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
