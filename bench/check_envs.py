"""Check maxent's built-in environments step by step against Gymnasium's own.

For Pendulum-v1, CartPole-v1 and MountainCarContinuous-v0, from several start states, with seeded
random action sequences and simple controllers (to reach the speed limit, the goal, the time limit,
and to end by termination on the very step the time limit falls), this script:

  1. runs Gymnasium's env as `gym.make(ID)` builds it (TimeLimit included): reset, then the start
     state written to `env.unwrapped.state`, then the actions until the episode ends;
  2. feeds the same actions (exact f32 values, one JSON per line) to
     `maxent env step --env ID --state ...` and reads its JSON lines;
  3. compares observation, reward and `terminated` at every step (the physics check), and checks
     `truncated`, the episode end and the `{"obs":[..],"reset":true}` line that follows it
     (the time-limit check, below).

Tolerance: |maxent - gym| <= RTOL * max(|gym|, |maxent|, scale) with RTOL = 1e-5 and `scale` the
component's natural size (its observation bound, e.g. 0.07 for MountainCar's velocity; 1 for
rewards), since maxent reports f32 and Gymnasium computes partly in f64, partly in f32.

Drift: chaotic or unstable dynamics amplify last-bit rounding differences (CartPole's pole is
unstable under an open-loop action sequence; the swinging pendulum is chaotic), so a long
trajectory can drift apart with neither side wrong. When a step disagrees, maxent is restarted from
Gymnasium's exact state before that step (`--state`, full precision) with the remaining actions. If
it then agrees, that was drift (counted as a re-sync); a disagreement on the first step from the
very same state is a real mismatch.

One-step checks: every 20th step is also run alone from Gymnasium's exact state before it, which
measures the per-step difference with no drift at all.

Time limit: Gymnasium's raw envs never truncate; `TimeLimit` sets `truncated = True` on every step
with elapsed >= max_episode_steps, also when the env terminated on that step. That rule does not
depend on the physics, so it is checked over maxent's whole first episode for every action
sequence, drifted or not; and after that episode ends maxent must print the reset line with a start
from Gymnasium's reset distribution. One CartPole sequence is made by driving maxent itself in
closed loop so that its episode terminates exactly on step 500 (open-loop replays of a balanced
pole drift too much to hit that step otherwise); MountainCar's is built on Gymnasium's side.

Prints one summary line per env (and a line per mismatch), then 'N passed, N failed'; exits 1 on
any mismatch.

Run from the repository root with the bench venv (bench/check_envs.sh creates it):
  bench/.venv/bin/python bench/check_envs.py [--maxent target/release/maxent] [--verbose]
"""

import argparse
import json
import math
import subprocess
import sys
from dataclasses import dataclass, field
from types import SimpleNamespace

import gymnasium as gym
import numpy as np

RTOL = 1e-5


# --- Policies: (obs, t, rng, env) -> action; `env` exposes .unwrapped.state for look-ahead ----

def uniform(lo, hi):
    return lambda: lambda obs, t, rng, env: float(rng.uniform(lo, hi))


def pendulum_pump():
    # Torque along the angular velocity: gains energy until the speed limit (8) clips.
    return lambda obs, t, rng, env: 2.0 if obs[2] >= 0 else -2.0


def cartpole_random():
    return lambda obs, t, rng, env: int(rng.integers(0, 2))


def _balance(obs):
    x, x_dot, theta, theta_dot = obs
    return 1 if theta + 0.5 * theta_dot + 0.05 * x + 0.1 * x_dot > 0 else 0


def cartpole_balance():
    def policy(obs, t, rng, env):
        a = _balance(obs)
        return a if rng.random() > 0.1 else 1 - a  # 10% random pushes

    return policy


def mountain_car_pump():
    return lambda obs, t, rng, env: 1.0 if obs[1] >= 0 else -1.0


def always(a):
    return lambda obs, t, rng, env: a


_SCRATCH = {}


def _steps_until_terminated(env_id, state, policy, limit):
    """On a scratch copy of Gymnasium's raw env: steps `policy` needs from `state` to terminate."""
    if env_id not in _SCRATCH:
        _SCRATCH[env_id] = gym.make(env_id).unwrapped
    scratch = _SCRATCH[env_id]
    scratch.reset(seed=0)
    scratch.state = np.array(state)
    obs = np.asarray(scratch.state, dtype=np.float32)
    for n in range(1, limit + 1):
        obs, _, terminated, _, _ = scratch.step(_gym_action(env_id, policy(obs, 0, None, None)))
        if terminated:
            return n
    return None


def ends_on_step(env_id, last, before, finish):
    """A policy that follows `before` until switching to `finish` (from then on) makes the
    episode terminate exactly on step `last`, judged by look-ahead in Gymnasium's physics."""

    def make():
        switched = [False]

        def policy(obs, t, rng, env):
            if not switched[0]:
                n = _steps_until_terminated(env_id, env.unwrapped.state, finish, last - t)
                switched[0] = n is not None and t + n == last
            return finish(obs, t, rng, env) if switched[0] else before(obs, t, rng, env)

        return policy

    return make


# --- The envs under test ---------------------------------------------------------------------

@dataclass
class EnvCase:
    env_id: str
    max_steps: int
    obs_scale: list  # natural size of each observation component, for the tolerance
    starts: list  # physical start states
    policies: dict  # name -> policy factory, run from every start with each seed
    crafted: list = field(default_factory=list)  # (name, start, policy factory, drive maxent?)

    def in_reset_distribution(self, obs):
        o = np.asarray(obs, dtype=np.float64)
        if self.env_id == "Pendulum-v1":
            return abs(o[0] ** 2 + o[1] ** 2 - 1) < 1e-5 and abs(o[2]) <= 1.0
        if self.env_id == "CartPole-v1":
            return bool(np.all(np.abs(o) <= 0.05 + 1e-7))
        return -0.6 - 1e-6 <= o[0] <= -0.4 + 1e-6 and o[1] == 0.0


def gym_reset_states(env_id, seeds):
    env = gym.make(env_id)
    out = []
    for s in seeds:
        env.reset(seed=s)
        out.append([float(v) for v in env.unwrapped.state])
    return out


def f32(xs):
    return [float(np.float32(v)) for v in xs]


def build_cases():
    pend_starts = [[math.pi, 0.0], [0.0, 0.0], [1.0, -0.5], [-2.5, 3.0], [3.1, 7.9]]
    pend_starts += gym_reset_states("Pendulum-v1", [1, 2, 3])
    cart_starts = [[0.0, 0.0, 0.0, 0.0], [2.3, 0.5, 0.0, 0.0], [0.0, 0.0, 0.2, 1.0],
                   [-0.1, -0.5, -0.05, 0.3]]
    cart_starts += gym_reset_states("CartPole-v1", [1, 2, 3])
    # Gymnasium keeps MountainCar's state in float32 after the first step, maxent throughout;
    # f32 start values make the two start states identical.
    car_bottom = f32([-math.pi / 6, 0.0])
    car_starts = [f32(s) for s in [[-0.5, 0.0], [-1.19, -0.05], [0.44, 0.07], [0.3, 0.0]]]
    car_starts += [car_bottom]
    car_starts += [f32(s) for s in gym_reset_states("MountainCarContinuous-v0", [1, 2, 3])]
    return [
        EnvCase("Pendulum-v1", 200, [1.0, 1.0, 8.0], pend_starts,
                {"uniform[-2,2]": uniform(-2, 2), "uniform[-3,3] (clipped)": uniform(-3, 3),
                 "pump (speed limit)": pendulum_pump}),
        EnvCase("CartPole-v1", 500, [2.4, 1.0, 0.21, 1.0], cart_starts,
                {"random": cartpole_random, "balance (10% random)": cartpole_balance},
                crafted=[("falls on step 500 (closed loop on maxent)", [0.0, 0.0, 0.0, 0.0],
                          ends_on_step("CartPole-v1", 500, lambda o, t, r, e: _balance(o),
                                       always(0)), True),
                         ("falls on step 500 (closed loop on maxent)", [0.01, 0.0, -0.01, 0.0],
                          ends_on_step("CartPole-v1", 500, lambda o, t, r, e: _balance(o),
                                       always(1)), True)]),
        EnvCase("MountainCarContinuous-v0", 999, [1.2, 0.07], car_starts,
                {"uniform[-1,1]": uniform(-1, 1), "uniform[-1.5,1.5] (clipped)": uniform(-1.5, 1.5),
                 "pump (goal)": mountain_car_pump},
                crafted=[("goal on step 999", car_bottom,
                          ends_on_step("MountainCarContinuous-v0", 999, always(0.0),
                                       mountain_car_pump()), False)]),
    ]


# --- Running both sides ----------------------------------------------------------------------

def _gym_action(env_id, a):
    if env_id == "CartPole-v1":
        return int(a)
    return np.array([a], dtype=np.float32)


def _json_action(env_id, a):
    if env_id == "CartPole-v1":
        return json.dumps(int(a))
    return json.dumps([float(np.float32(a))])  # the exact f32 value Gymnasium gets


def _obs_of_state(env_id, state):
    s = np.asarray(state, dtype=np.float64)
    if env_id == "Pendulum-v1":
        return np.array([np.cos(s[0]), np.sin(s[0]), s[1]], dtype=np.float32)
    return s.astype(np.float32)


def _state_arg(state):
    return ",".join(repr(float(v)) for v in state)


@dataclass
class GymEpisode:
    actions: list
    states: list  # states[j]: Gymnasium's physical state after j steps (exact, for --state)
    obs: list  # obs[j] after j steps (obs[0]: the start)
    rewards: list  # rewards[j-1], terminated[j-1], truncated[j-1]: step j
    terminated: list
    truncated: list


def run_gym(case, start, policy, seed, replay=None):
    """One episode in Gymnasium from `start`, acting by `policy` (or replaying `replay`)."""
    env = gym.make(case.env_id)
    env.reset(seed=seed)
    env.unwrapped.state = np.array(start, dtype=np.float64)
    rng = np.random.default_rng(seed)
    obs = _obs_of_state(case.env_id, start)
    ep = GymEpisode([], [np.array(env.unwrapped.state)], [obs], [], [], [])
    for t in range(case.max_steps if replay is None else min(case.max_steps, len(replay))):
        a = policy(obs, t, rng, env) if replay is None else replay[t]
        if case.env_id != "CartPole-v1":
            a = float(np.float32(a))
        obs, r, terminated, truncated, _ = env.step(_gym_action(case.env_id, a))
        ep.actions.append(a)
        ep.states.append(np.array(env.unwrapped.state))
        ep.obs.append(np.asarray(obs, dtype=np.float32))
        ep.rewards.append(float(r))
        ep.terminated.append(bool(terminated))
        ep.truncated.append(bool(truncated))
        if terminated or truncated:
            break
    env.close()
    return ep


def run_maxent(maxent, env_id, state, actions):
    """Returns (start obs, [step dicts]); a step that ended an episode carries 'reset_obs'."""
    text = "".join(_json_action(env_id, a) + "\n" for a in actions)
    p = subprocess.run([maxent, "env", "step", "--env", env_id, "--state", _state_arg(state)],
                       input=text, capture_output=True, text=True, check=False)
    if p.returncode != 0:
        raise RuntimeError(f"maxent env step failed ({p.returncode}): {p.stderr.strip()}")
    lines = [json.loads(l) for l in p.stdout.splitlines() if l.strip()]
    start, steps = lines[0]["obs"], []
    for d in lines[1:]:
        if d.get("reset"):
            steps[-1]["reset_obs"] = d["obs"]
        else:
            steps.append(d)
    return start, steps


def drive_maxent(maxent, case, start, policy, seed):
    """Runs `policy` in closed loop on maxent's own observations; returns the actions taken."""
    p = subprocess.Popen([maxent, "env", "step", "--env", case.env_id, "--state",
                          _state_arg(start)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         text=True, bufsize=1)
    rng = np.random.default_rng(seed)
    obs = json.loads(p.stdout.readline())["obs"]
    view = SimpleNamespace(unwrapped=SimpleNamespace(state=None))
    actions = []
    for t in range(case.max_steps):
        view.unwrapped.state = np.array(obs, dtype=np.float64)  # f32 obs as the look-ahead state
        a = policy(np.array(obs, dtype=np.float32), t, rng, view)
        p.stdin.write(_json_action(case.env_id, a) + "\n")
        p.stdin.flush()
        d = json.loads(p.stdout.readline())
        actions.append(a)
        if d["terminated"] or d["truncated"]:
            break
        obs = d["obs"]
    p.stdin.close()
    p.stdout.read()
    p.wait()
    return actions


# --- Comparison ------------------------------------------------------------------------------

@dataclass
class Stats:
    episodes: int = 0
    steps: int = 0
    resyncs: int = 0
    resync_steps: list = field(default_factory=list)
    max_obs_abs: float = 0.0
    max_obs_rel: float = 0.0
    max_rew_abs: float = 0.0
    max_rew_rel: float = 0.0
    one_steps: int = 0  # one-step checks from Gymnasium's exact state
    one_step_obs_rel: float = 0.0
    one_step_rew_rel: float = 0.0
    limit_reached: int = 0  # maxent episodes that reached the time limit
    limit_and_terminated: int = 0  # ... and terminated on that same step
    mismatches: list = field(default_factory=list)


def rel_diff(m, g, scale):
    return abs(m - g) / max(abs(g), abs(m), scale)


def physics_mismatch(case, m, ep, j, stats):
    """Fields of maxent's step dict `m` that disagree with Gymnasium's step j (1-based)."""
    bad = []
    g_obs = ep.obs[j]
    if len(m["obs"]) != len(g_obs):
        return [("obs", list(map(float, g_obs)), m["obs"])]
    rels = [rel_diff(a, b, s) for a, b, s in zip(m["obs"], g_obs, case.obs_scale)]
    r_rel = rel_diff(m["reward"], ep.rewards[j - 1], 1.0)
    if max(rels) > RTOL:
        bad.append(("obs", list(map(float, g_obs)), m["obs"]))
    if r_rel > RTOL:
        bad.append(("reward", ep.rewards[j - 1], m["reward"]))
    if m["terminated"] != ep.terminated[j - 1]:
        bad.append(("terminated", ep.terminated[j - 1], m["terminated"]))
    if not bad:
        stats.max_obs_abs = max([stats.max_obs_abs] + [abs(a - b) for a, b in zip(m["obs"], g_obs)])
        stats.max_obs_rel = max([stats.max_obs_rel] + rels)
        stats.max_rew_abs = max(stats.max_rew_abs, abs(m["reward"] - ep.rewards[j - 1]))
        stats.max_rew_rel = max(stats.max_rew_rel, r_rel)
    return bad


def check_physics(maxent, case, label, ep, stats, verbose):
    n = len(ep.actions)
    k = 0  # the current maxent run starts from Gymnasium's state after k steps
    while k < n:
        m_start, m_steps = run_maxent(maxent, case.env_id, ep.states[k].tolist(), ep.actions[k:])
        if max(rel_diff(a, b, s) for a, b, s in zip(m_start, ep.obs[k], case.obs_scale)) > RTOL:
            stats.mismatches.append(f"{label}: obs after {k} steps: gym "
                                    f"{list(map(float, ep.obs[k]))} maxent start {m_start}")
        if len(m_steps) < n - k:
            stats.mismatches.append(f"{label}: maxent printed {len(m_steps)} steps for "
                                    f"{n - k} actions")
            return
        next_k = None
        for i, m in enumerate(m_steps):
            j = k + i + 1  # the episode's step number
            bad = physics_mismatch(case, m, ep, j, stats)
            if bad and i == 0:
                # From Gymnasium's exact state: a real mismatch. Go on from its next state.
                for f, g, mv in bad:
                    stats.mismatches.append(
                        f"{label}: step {j} (action {ep.actions[j - 1]!r}, state before "
                        f"{ep.states[j - 1].tolist()}): {f} gym {g} maxent {mv}")
                next_k = j
                break
            if bad:
                # Drifted apart: re-check from Gymnasium's state before step j.
                stats.resyncs += 1
                stats.resync_steps.append(j)
                if verbose:
                    f, g, mv = bad[0]
                    print(f"  drift {label} step {j}: {f} gym {g} maxent {mv}; restarting there")
                next_k = j - 1
                break
            stats.steps += 1
        if next_k is None:
            return
        k = next_k


def check_one_steps(maxent, case, label, ep, stats, every):
    """Every `every`-th step once more, from Gymnasium's exact state before it: one-step error."""
    for j in range(1, len(ep.actions) + 1, every):
        _, m_steps = run_maxent(maxent, case.env_id, ep.states[j - 1].tolist(), [ep.actions[j - 1]])
        m, g_obs = m_steps[0], ep.obs[j]
        stats.one_steps += 1
        stats.one_step_obs_rel = max([stats.one_step_obs_rel] + [
            rel_diff(a, b, sc) for a, b, sc in zip(m["obs"], g_obs, case.obs_scale)])
        stats.one_step_rew_rel = max(stats.one_step_rew_rel,
                                     rel_diff(m["reward"], ep.rewards[j - 1], 1.0))
        for f, g, mv in physics_mismatch(case, m, ep, j, Stats()):
            stats.mismatches.append(
                f"{label}: one-step check of step {j} (action {ep.actions[j - 1]!r}, state "
                f"before {ep.states[j - 1].tolist()}): {f} gym {g} maxent {mv}")


def check_time_limit(maxent, case, label, start, actions, stats):
    """Gymnasium's TimeLimit rule over maxent's first episode, and the reset line after it."""
    _, m_steps = run_maxent(maxent, case.env_id, start, actions)
    for j, m in enumerate(m_steps, start=1):
        want = j >= case.max_steps
        if m["truncated"] != want:
            why = (" (Gymnasium's TimeLimit sets truncated=True once elapsed >= "
                   f"max_episode_steps={case.max_steps}, also on a terminal step)" if want else "")
            stats.mismatches.append(f"{label}: maxent step {j}: terminated {m['terminated']}, "
                                    f"truncated gym {want} maxent {m['truncated']}{why}")
        if j == case.max_steps:
            stats.limit_reached += 1
            stats.limit_and_terminated += bool(m["terminated"])
        if m["terminated"] or m["truncated"] or j >= case.max_steps:
            if "reset_obs" not in m:
                stats.mismatches.append(f"{label}: no reset line after maxent's step {j}")
            elif not case.in_reset_distribution(m["reset_obs"]):
                stats.mismatches.append(f"{label}: reset obs {m['reset_obs']} after step {j} is "
                                        "outside the reset distribution")
            return


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--maxent", default="target/release/maxent")
    ap.add_argument("--seeds", type=int, default=2, help="seeded episodes per (start, policy)")
    ap.add_argument("--one-step-every", type=int, default=20,
                    help="also check every Nth step alone from Gymnasium's exact state (20)")
    ap.add_argument("--verbose", action="store_true", help="print each drift re-sync")
    a = ap.parse_args()

    passed = failed = 0
    for case in build_cases():
        stats = Stats()
        runs = [(name, s, make, seed, False) for s in case.starts
                for name, make in case.policies.items() for seed in range(a.seeds)]
        runs += [(name, s, make, 0, drive) for name, s, make, drive in case.crafted]
        lengths, ends = [], {"terminated": 0, "truncated": 0}
        for name, start, make, seed, drive in runs:
            label = f"{case.env_id} start={start} policy='{name}' seed={seed}"
            if drive:
                actions = drive_maxent(a.maxent, case, start, make(), seed)
                ep = run_gym(case, start, None, seed, replay=actions)
            else:
                ep = run_gym(case, start, make(), seed)
                actions = ep.actions
            stats.episodes += 1
            lengths.append(len(ep.actions))
            ends["terminated" if ep.terminated[-1] else "truncated"] += 1
            check_physics(a.maxent, case, label, ep, stats, a.verbose)
            check_one_steps(a.maxent, case, label, ep, stats, a.one_step_every)
            check_time_limit(a.maxent, case, label, start, actions, stats)
        ok = not stats.mismatches
        passed += ok
        failed += not ok
        print(f"{case.env_id}: {'PASS' if ok else 'FAIL'}  {stats.episodes} episodes in "
              f"Gymnasium ({ends['terminated']} terminated, {ends['truncated']} truncated, "
              f"lengths {min(lengths)}-{max(lengths)}), {stats.steps} steps matched: "
              f"max |d obs| {stats.max_obs_abs:.3g} (rel {stats.max_obs_rel:.3g}), "
              f"max |d reward| {stats.max_rew_abs:.3g} (rel {stats.max_rew_rel:.3g}); "
              f"{stats.resyncs} re-syncs after drift"
              + (f" (earliest at step {min(stats.resync_steps)})" if stats.resyncs else "")
              + f"; {stats.one_steps} one-step checks from identical states: max rel d obs "
              f"{stats.one_step_obs_rel:.3g}, reward {stats.one_step_rew_rel:.3g}"
              + f"; time limit reached in maxent {stats.limit_reached} times, "
              f"{stats.limit_and_terminated} of them on a terminal step; "
              f"{len(stats.mismatches)} mismatches")
        for msg in stats.mismatches[:20]:
            print(f"  MISMATCH {msg}")
        if len(stats.mismatches) > 20:
            print(f"  ... {len(stats.mismatches) - 20} more")
    print(f"{passed} passed, {failed} failed")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
