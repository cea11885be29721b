#!/usr/bin/env python3
"""An actor in Python: steps any Gymnasium environment and feeds its transitions into a maxent
replay service, in batches, each a unary InsertBatch call (acknowledged once durable).

    maxent replay --listen 127.0.0.1:50051 --data-dir /tmp/replay --env Pendulum-v1 &
    python examples/gym_actor.py --replay http://127.0.0.1:50051 --env Pendulum-v1 \
        --steps 2000 --actor-id 7                      # random actions
    python examples/gym_actor.py --replay ... --policy http://127.0.0.1:50061   # the policy's

Actions are random (the action space's own sampler, seeded) unless --policy names a
PolicyService, whose stochastic policy then acts (--deterministic for its mode), one request
per step (a unary Act call). terminated and
truncated are shipped separately, so a time-limit end still bootstraps in the learner. Each
transition carries the actor id, an episode id unique to this actor ((actor_id << 32) + the
episode's index) and the policy version that acted (0 for random actions). Observations are
flattened to float32; a discrete action is one float holding its index.

Ends with one JSON line: {"steps", "inserted", "batches", "episodes", "terminated",
"truncated", "mean_return", ...}.
"""

import argparse
import json
import sys

import _path  # noqa: F401  (the package from this checkout)
import gymnasium as gym
import numpy as np

from maxent_client import PolicyClient, ReplayWriter


def flat(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float32).ravel()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--replay", required=True,
                   help="ReplayService endpoint, http://HOST:PORT (or unix:PATH: maxent replay --uds PATH)")
    p.add_argument("--env", default="Pendulum-v1", help="Gymnasium id")
    p.add_argument("--steps", type=int, default=1000, help="env steps to take and ship")
    p.add_argument("--actor-id", type=int, default=0)
    p.add_argument("--policy", help="PolicyService endpoint (http://HOST:PORT or unix:PATH); random actions without it")
    p.add_argument("--deterministic", action="store_true", help="the policy's mode, not samples")
    p.add_argument("--table", default="replay")
    p.add_argument("--batch-size", type=int, default=256, help="transitions per insert")
    p.add_argument("--seed", type=int, default=None, help="default: the actor id")
    a = p.parse_args(argv)
    seed = a.actor_id if a.seed is None else a.seed

    env = gym.make(a.env)
    discrete = isinstance(env.action_space, gym.spaces.Discrete)
    env.action_space.seed(seed)
    pi = PolicyClient(a.policy) if a.policy else None
    if pi is not None:
        spec = pi.spec()
        if spec.env_id and spec.env_id != a.env:
            print(f"error: the policy at {a.policy} acts in {spec.env_id}, not {a.env}", file=sys.stderr)
            return 2

    writer = ReplayWriter(a.replay, table=a.table, actor_id=a.actor_id, batch_size=a.batch_size)
    episodes = n_term = n_trunc = 0
    returns = []
    obs, _ = env.reset(seed=seed)
    ret = 0.0
    try:
        for _ in range(a.steps):
            if pi is not None:
                r = pi.act(flat(obs)[None, :], deterministic=a.deterministic)
                action_wire, version = r.actions[0], r.policy_version
                action_env = int(round(float(action_wire[0]))) if discrete else action_wire
            else:
                action_env, version = env.action_space.sample(), 0
                action_wire = flat(action_env)
            next_obs, reward, terminated, truncated, _ = env.step(action_env)
            writer.add(
                flat(obs), flat(action_wire), float(reward), flat(next_obs),
                bool(terminated), bool(truncated),
                episode_id=(a.actor_id << 32) + episodes, policy_version=version,
            )
            ret += float(reward)
            if terminated or truncated:
                n_term += int(bool(terminated))
                n_trunc += int(bool(truncated) and not terminated)
                returns.append(ret)
                episodes += 1
                ret = 0.0
                obs, _ = env.reset()
            else:
                obs = next_obs
        writer.flush()
    finally:
        writer.close()
        if pi is not None:
            pi.close()
        env.close()

    print(json.dumps({
        "env": a.env,
        "actor_id": a.actor_id,
        "steps": a.steps,
        "inserted": writer.inserted,
        "batches": writer.batches,
        "episodes": episodes,
        "terminated": n_term,
        "truncated": n_trunc,
        "mean_return": (sum(returns) / len(returns)) if returns else None,
        "policy": a.policy or "random",
    }))
    return 0


if __name__ == "__main__":
    sys.exit(main())
