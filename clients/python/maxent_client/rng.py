"""maxent's own random generator (xoshiro256++ seeded through splitmix64, core/src/rng.rs), so
a Python rollout can start its episodes in exactly the states ``maxent train`` evaluated from.

``maxent train --seed S`` evaluates the deterministic policy on episodes whose resets draw, in
order, from ``Rng::seed(S + 1_000_003)`` (learner/src/eval.rs; the deterministic policy itself
draws nothing). Pendulum-v1's reset draws θ ~ U[-π, π) and then θ̇ ~ U[-1, 1), as Gymnasium's.
"""

import math
from typing import List, Tuple

_M = (1 << 64) - 1

# train.rs: the evaluation's seed is the run's seed plus this.
EVAL_SEED_OFFSET = 1_000_003


def _splitmix64(z: int) -> int:
    z = (z + 0x9E3779B97F4A7C15) & _M
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9 & _M
    z = (z ^ (z >> 27)) * 0x94D049BB133111EB & _M
    return z ^ (z >> 31)


def _rotl(x: int, k: int) -> int:
    return ((x << k) | (x >> (64 - k))) & _M


class Xoshiro256pp:
    """The same sequence as maxent's ``Rng::seed(seed)``."""

    def __init__(self, seed: int):
        z = seed & _M
        self.s = []
        for _ in range(4):
            z = (z + 0x9E3779B97F4A7C15) & _M
            self.s.append(_splitmix64(z))

    def next_u64(self) -> int:
        s = self.s
        result = (_rotl((s[0] + s[3]) & _M, 23) + s[0]) & _M
        t = (s[1] << 17) & _M
        s[2] ^= s[0]
        s[3] ^= s[1]
        s[1] ^= s[2]
        s[0] ^= s[3]
        s[2] ^= t
        s[3] = _rotl(s[3], 45)
        return result

    def uniform(self) -> float:
        return (self.next_u64() >> 11) * (1.0 / (1 << 53))

    def uniform_in(self, lo: float, hi: float) -> float:
        return lo + (hi - lo) * self.uniform()


def maxent_eval_starts(env_id: str, train_seed: int, episodes: int) -> List[Tuple[float, ...]]:
    """The start states (``env.unwrapped.state``) of ``maxent train --seed train_seed``'s
    evaluation episodes. Only Pendulum-v1's reset is mirrored here."""
    if env_id != "Pendulum-v1":
        raise ValueError(f"maxent's evaluation starts are mirrored for Pendulum-v1 only, not {env_id}")
    rng = Xoshiro256pp((train_seed + EVAL_SEED_OFFSET) & _M)
    out = []
    for _ in range(episodes):
        theta = rng.uniform_in(-math.pi, math.pi)
        theta_dot = rng.uniform_in(-1.0, 1.0)
        out.append((theta, theta_dot))
    return out
