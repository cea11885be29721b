"""The `imitation` library's AIRL on a maxent demos file, scored on the env's true reward.

    bench/.venv-irl/bin/python bench/imitation_airl.py --demos runs/irl-mujoco/HalfCheetah-v5/demos.safetensors \
        --env HalfCheetah-v5 --steps 300000 --seed 1 --gen ppo --out results.jsonl

The counterpart of `maxent up --irl DEMOS` (bench/compare_irl.sh runs both): the same
demonstrations (a `maxent-demos-v1` safetensors file, core/src/demos.rs), the same Gymnasium env,
the same env-step budget, the same evaluation episodes and the same normalization
(ret - random) / (expert - random).

Demonstrations. The file's rows become one `imitation.data.types.Transitions`: obs =
`observations`, acts = `actions`, next_obs = `next_observations` (the final observation at an
episode's end, never a reset one), dones = the last row of each episode (`episode_starts`), which
is the row with `terminated` or `truncated` set. That is what imitation's own data holds: its
generator samples (BufferingWrapper) and flattened trajectories mark every episode end done,
a time-limit cut included, and AIRL's shaped reward zeroes the potential of a done next state.
The true `rewards` are read only for the default --expert-return (mean episode return).

Hyperparameters. With --gen ppo (the default) they are imitation's tuned AIRL benchmark settings
for the env family, src/imitation/scripts/config/tuned_hps/airl_seals_<env>_best_hp_eval.json in
imitation v1.0.1 (TUNED below; the file is named in each JSON line as "hp"), with the defaults
of imitation's scripts for what those files leave out: 8 envs in one vector env
(scripts/ingredients/environment.py: num_vec 8), PPO n_steps = rl.batch_size / 8
(scripts/ingredients/rl.py), the discriminator's optimizer Adam with torch's defaults
(algorithms/adversarial/common.py), and the reward net BasicShapedRewardNet (reward MLP on
(s, a) with hidden sizes (32,), potential MLP on s (32, 32), discount 0.99;
rewards/reward_nets.py) with a RunningNorm on
its inputs, wrapped in NormalizedRewardNet(RunningNorm) (scripts/ingredients/reward.py). Those
files were tuned on seals/<Env>-v1 (fixed-horizon variants, position in the observation) for 1e7
env steps; here the env is the plain Gymnasium id the demos were recorded on, and the budget is
whatever --steps says (bench/compare_irl.sh: 300k, a thirtieth of that).

--gen sac. imitation's AIRL accepts an off-policy generator: `STOCHASTIC_POLICIES` in
algorithms/adversarial/airl.py includes SB3's SACPolicy, and
AdversarialTrainer._get_log_policy_act_prob computes log pi(a|s) from the SAC actor's squashed
Gaussian. No tuned AIRL+SAC setting ships with imitation, so: SAC with SB3's defaults and
learning_starts 10000 (maxent's MuJoCo presets, deploy/presets/*-v5.toml, and
bench/sb3_mujoco.py; gamma 0.9999 on Swimmer), one env, buffer = --steps; the discriminator
settings of the env's tuned file (demo batch, reward net), one round = 1000 env steps
(gen_train_timesteps) with the disc updates per round scaled so that the discriminator sees as
many samples per env step as in the PPO setting (16 per 8192 steps -> 2 per 1000), and the disc's
generator buffer = one round (imitation's default). As imitation's train_adversarial script does
for SAC, SAC's replay buffer relabels sampled transitions with the current learned reward
(policies/replay_buffer_wrapper.py: ReplayBufferRewardWrapper, update_stats=False); our
relabel function flattens SB3's (batch, 1) `dones` to (batch,), which BasicShapedRewardNet needs
(passed as they are, (1 - done) * potential would broadcast to (batch, batch) in
ShapedRewardNet.forward and fail its shape assertion, going by the code). SB3's buffer clears `done` at a time-limit cut, so the relabelled
reward keeps the potential there while the discriminator's own batches zero it (see above).

Training runs in whole AIRL rounds (one round = gen_train_timesteps env steps: 8192 for the
HalfCheetah PPO setting, 1000 for SAC). Every --eval-every steps it calls
`trainer.train(k * round)` for the k rounds that end closest to the next multiple of
--eval-every, and the last call ends on the round boundary closest to --steps (never zero
rounds), so "step" in the output is the true env-step count (303,104 for 300k with PPO on
HalfCheetah). After each chunk the generator policy (trainer.gen_algo) is evaluated
deterministically on a plain gymnasium.make(ENV): --eval-episodes episodes, episode i reset with
seed `seed + 1_000_003 + i` (or --eval-seed + i): the reset seeds of maxent's own evaluation
(learner/src/eval.rs: eval_seed) and of bench/sb3_mujoco.py. Without --random-return it measures
uniform random actions on those same episodes (action_space seeded with the reset seed).

Output: one JSON line per evaluation, on stdout and appended to --out:
  {"system": "imitation-airl", "kind": "eval", "gen", "env", "seed", "step", "return_mean",
   "return_std", "normalized", "expert_return", "random_return", "wall_s", "train_s", "hp"}
wall_s counts from just after the imports (demos loading, set-up and evaluations included);
train_s leaves the evaluations out. Progress and the settings used go to stderr; imitation's
own logs (disc loss/accuracy, PPO or SAC stats, the true episode return in
gen/rollout/ep_rew_mean) go to CSV files under --log-dir.

CPU: torch runs with one thread (torch.set_num_threads(1)), so on the 2-core bench machine
the comparison with `maxent up --actors 2` is not skewed by intra-op threads; the 8 PPO envs are
stepped in this process (DummyVecEnv) unless --parallel. Run with OMP_NUM_THREADS=1 as well.
"""

import argparse
import json
import math
import os
import struct
import sys
import time

import numpy as np
import torch

# One intra-op thread (set before any torch work), as bench/sb3_mujoco.py does.
torch.set_num_threads(1)
try:
    torch.set_num_interop_threads(1)
except RuntimeError:  # only allowed before the first inter-op parallel work
    pass

import gymnasium as gym  # noqa: E402
import safetensors.numpy  # noqa: E402
import stable_baselines3 as sb3  # noqa: E402
import stable_baselines3.common.logger  # noqa: E402,F401  (imported before the stub below)
import stable_baselines3.common.utils  # noqa: E402,F401
from stable_baselines3.common import buffers  # noqa: E402


def _import_imitation():
    """Imports the parts of imitation used here.

    imitation/algorithms/adversarial/common.py imports torch.utils.tensorboard at module level,
    which needs the `tensorboard` package, but only uses it with init_tensorboard=True (never
    set here). When tensorboard is not installed (bench/requirements-irl.txt leaves it out), a
    stand-in module whose SummaryWriter raises is registered instead. SB3 was imported first
    and saw the real ImportError, so its own TensorBoard support stays off.
    """
    global airl, types, logger, networks, reward_nets, policies_base, util
    global ReplayBufferRewardWrapper, imitation_version
    import importlib
    import types as pytypes

    try:
        importlib.import_module("torch.utils.tensorboard")
    except ImportError:
        stub = pytypes.ModuleType("torch.utils.tensorboard")

        class SummaryWriter:
            def __init__(self, *args, **kwargs):
                raise RuntimeError("tensorboard is not installed in this venv")

        stub.SummaryWriter = SummaryWriter
        sys.modules["torch.utils.tensorboard"] = stub
        setattr(sys.modules["torch.utils"], "tensorboard", stub)
    import imitation
    from imitation.algorithms.adversarial import airl
    from imitation.data import types
    from imitation.policies import base as policies_base
    from imitation.policies.replay_buffer_wrapper import ReplayBufferRewardWrapper
    from imitation.rewards import reward_nets
    from imitation.util import logger, networks, util

    imitation_version = getattr(imitation, "__version__", "?")


EVAL_SEED_OFFSET = 1_000_003  # maxent's learner/src/eval.rs EVAL_SEED_OFFSET
TUNED_DIR = "src/imitation/scripts/config/tuned_hps"

# imitation v1.0.1's tuned AIRL settings, from TUNED_DIR/airl_seals_<name>_best_hp_eval.json:
# algorithm_kwargs (demo_batch_size, gen_replay_buffer_capacity, n_disc_updates_per_round),
# rl.batch_size (env steps per PPO rollout, all envs together), rl.rl_kwargs (PPO) and the
# policy: "ff32" = imitation.policies.base.FeedForward32Policy (net_arch [32, 32], tanh);
# "mlp64relu" = SB3 MlpPolicy with ReLU and pi/vf [64, 64]. Every file uses
# NormalizeFeaturesExtractor(RunningNorm) for the policy and BasicShapedRewardNet with
# normalize_input_layer=RunningNorm plus normalize_output_layer=RunningNorm for the reward.
TUNED = {
    "half_cheetah": dict(
        demo_batch_size=2048, gen_replay_buffer_capacity=512, n_disc_updates_per_round=16,
        rl_batch_size=8192, policy="ff32",
        ppo=dict(batch_size=64, clip_range=0.1, ent_coef=0.0005544771755195421,
                 gae_lambda=0.95, gamma=0.95, learning_rate=0.00047248619386801587,
                 max_grad_norm=0.8, n_epochs=5, vf_coef=0.11483689492120866)),
    "hopper": dict(
        demo_batch_size=2048, gen_replay_buffer_capacity=8192, n_disc_updates_per_round=16,
        rl_batch_size=8192, policy="mlp64relu",
        ppo=dict(batch_size=512, clip_range=0.1, ent_coef=0.009709494745755033,
                 gae_lambda=0.98, gamma=0.995, learning_rate=0.0005807211840258373,
                 max_grad_norm=0.9, n_epochs=20, vf_coef=0.20315938606555833)),
    "ant": dict(
        demo_batch_size=8192, gen_replay_buffer_capacity=8192, n_disc_updates_per_round=16,
        rl_batch_size=8192, policy="ff32",
        ppo=dict(batch_size=16, clip_range=0.3, ent_coef=3.27750078482474e-6,
                 gae_lambda=0.8, gamma=0.995, learning_rate=3.249429831179079e-5,
                 max_grad_norm=0.9, n_epochs=10, vf_coef=0.4351450387648799)),
    "walker": dict(
        demo_batch_size=512, gen_replay_buffer_capacity=16384, n_disc_updates_per_round=16,
        rl_batch_size=16384, policy="mlp64relu",
        ppo=dict(batch_size=128, clip_range=0.4, ent_coef=0.002003867232707145,
                 gae_lambda=0.92, gamma=0.98, learning_rate=3.052170958603811e-05,
                 max_grad_norm=0.6, n_epochs=20, vf_coef=0.6167177795726859)),
    "swimmer": dict(
        demo_batch_size=128, gen_replay_buffer_capacity=16384, n_disc_updates_per_round=16,
        rl_batch_size=16384, policy="mlp64relu",
        ppo=dict(batch_size=64, clip_range=0.1, ent_coef=0.006137718463434523,
                 gae_lambda=0.95, gamma=0.999, learning_rate=0.0013390060486393868,
                 max_grad_norm=2, n_epochs=5, vf_coef=0.6162112311062333)),
}
ENV_FAMILY = {"HalfCheetah": "half_cheetah", "Hopper": "hopper", "Ant": "ant",
              "Walker2d": "walker", "Swimmer": "swimmer"}
NUM_VEC = 8  # imitation/scripts/ingredients/environment.py: num_vec

# --gen sac (no tuned file exists; see the module doc).
SAC_ROUND = 1000
SAC_LEARNING_STARTS = 10_000


def log(msg):
    print(f"[imitation-airl] {msg}", file=sys.stderr, flush=True)


# --- demos ---------------------------------------------------------------------------------

def read_metadata(path):
    """The `__metadata__` strings of a safetensors file (its JSON header, read directly)."""
    with open(path, "rb") as f:
        (n,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(n))
    return header.get("__metadata__", {}) or {}


def load_demos(path):
    """The demos file as arrays plus its episodes' returns; checks the layout it relies on."""
    meta = read_metadata(path)
    if meta.get("format") != "maxent-demos-v1":
        sys.exit(f"{path}: format is {meta.get('format')!r}, expected 'maxent-demos-v1'")
    d = safetensors.numpy.load_file(path)
    for name in ["observations", "actions", "next_observations", "rewards", "terminated",
                 "truncated", "episode_starts"]:
        if name not in d:
            sys.exit(f"{path}: missing tensor {name}")
    n = len(d["observations"])
    starts = d["episode_starts"].astype(np.int64)
    if n == 0 or len(starts) == 0 or starts[0] != 0 or np.any(np.diff(starts) <= 0) \
            or starts[-1] >= n:
        sys.exit(f"{path}: episode_starts {starts[:5]}... does not split {n} rows into episodes")
    ends = np.zeros(n, dtype=bool)
    ends[np.append(starts[1:], n) - 1] = True
    flags = (d["terminated"] != 0) | (d["truncated"] != 0)
    if not np.array_equal(ends, flags):
        sys.exit(f"{path}: the terminated/truncated flags do not match episode_starts")
    bounds = list(zip(starts, np.append(starts[1:], n)))
    returns = [float(np.sum(d["rewards"][a:b], dtype=np.float64)) for a, b in bounds]
    return d, ends, returns, meta


def make_transitions(d, ends, venv):
    obs_dtype = venv.observation_space.dtype
    act_dtype = venv.action_space.dtype
    obs = np.ascontiguousarray(d["observations"], dtype=obs_dtype)
    next_obs = np.ascontiguousarray(d["next_observations"], dtype=obs_dtype)
    acts = np.ascontiguousarray(d["actions"], dtype=act_dtype)
    if obs.shape[1:] != venv.observation_space.shape or \
            acts.shape[1:] != venv.action_space.shape:
        sys.exit(f"demos have observations {obs.shape[1:]} and actions {acts.shape[1:]}, the env "
                 f"{venv.observation_space.shape} and {venv.action_space.shape}")
    infos = np.array([{} for _ in range(len(obs))], dtype=object)
    return types.Transitions(obs=obs, acts=acts, infos=infos, next_obs=next_obs,
                             dones=ends.copy())


# --- evaluation ----------------------------------------------------------------------------

def run_episodes(env_id, episodes, seed_base, act):
    env = gym.make(env_id)
    returns, lengths = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed_base + i)
        env.action_space.seed(seed_base + i)
        ret, steps, done = 0.0, 0, False
        while not done:
            obs, r, term, trunc, _ = env.step(act(env, obs))
            ret += float(r)
            steps += 1
            done = term or trunc
        returns.append(ret)
        lengths.append(steps)
    env.close()
    return float(np.mean(returns)), float(np.std(returns)), float(np.mean(lengths))


def evaluate_policy(model, env_id, episodes, seed_base):
    return run_episodes(env_id, episodes, seed_base,
                        lambda env, obs: model.predict(obs, deterministic=True)[0])


def evaluate_random(env_id, episodes, seed_base):
    return run_episodes(env_id, episodes, seed_base, lambda env, obs: env.action_space.sample())


# --- set-up --------------------------------------------------------------------------------

def family_of(env_id):
    base = env_id.split("/")[-1].split("-")[0]
    return ENV_FAMILY.get(base)


def build(args, hp, venv):
    """The generator, the reward net and the AIRL trainer."""
    reward_net = reward_nets.BasicShapedRewardNet(
        venv.observation_space, venv.action_space,
        normalize_input_layer=networks.RunningNorm)
    reward_net = reward_nets.NormalizedRewardNet(reward_net, networks.RunningNorm)
    if args.gen == "ppo":
        kw = dict(hp["ppo"])
        n_steps = hp["rl_batch_size"] // venv.num_envs
        if n_steps * venv.num_envs != hp["rl_batch_size"]:
            sys.exit(f"--n-envs {venv.num_envs} does not divide rl.batch_size {hp['rl_batch_size']}")
        features = dict(features_extractor_class=policies_base.NormalizeFeaturesExtractor,
                        features_extractor_kwargs=dict(normalize_class=networks.RunningNorm))
        if hp["policy"] == "ff32":
            policy, policy_kwargs = policies_base.FeedForward32Policy, features
        else:
            policy = "MlpPolicy"
            policy_kwargs = dict(features, activation_fn=torch.nn.ReLU,
                                 net_arch=dict(pi=[64, 64], vf=[64, 64]))
        gen = sb3.PPO(policy, venv, n_steps=n_steps, policy_kwargs=policy_kwargs,
                      seed=args.seed, device="cpu", verbose=0, **kw)
        gen_settings = dict(algo="PPO", policy=str(getattr(policy, "__name__", policy)),
                            n_steps=n_steps, **kw)
        round_steps = None  # imitation's default: n_envs * n_steps
    else:
        # SAC's replay buffer relabels each sampled batch with the current learned reward (as
        # imitation's scripts/train_adversarial.py sets it up), its (batch, 1) dones flattened
        # for the shaped reward net.
        def relabel(state, action, next_state, done):
            return reward_net.predict_processed(state, action, next_state,
                                                np.asarray(done).reshape(-1),
                                                update_stats=False)

        kw = dict(learning_starts=args.learning_starts, buffer_size=max(args.steps, 1),
                  replay_buffer_class=ReplayBufferRewardWrapper,
                  replay_buffer_kwargs=dict(replay_buffer_class=buffers.ReplayBuffer,
                                            reward_fn=relabel))
        if args.env.startswith("Swimmer"):
            kw["gamma"] = 0.9999
        gen = sb3.SAC("MlpPolicy", venv, seed=args.seed, device="cpu", verbose=0, **kw)
        gen_settings = dict(algo="SAC", policy="MlpPolicy [256, 256]",
                            learning_starts=args.learning_starts, buffer_size=kw["buffer_size"],
                            gamma=gen.gamma, batch_size=gen.batch_size,
                            learning_rate=args_lr(gen), relabel=True)
        round_steps = args.round_steps or SAC_ROUND
    custom_logger = logger.configure(args.log_dir, ["csv"])
    trainer = airl.AIRL(
        demonstrations=args.transitions,
        demo_batch_size=args.demo_batch_size,
        venv=venv,
        gen_algo=gen,
        reward_net=reward_net,
        n_disc_updates_per_round=args.n_disc_updates,
        gen_replay_buffer_capacity=args.gen_replay_capacity,
        gen_train_timesteps=round_steps,
        custom_logger=custom_logger,
        log_dir=args.log_dir,
        init_tensorboard=False,
        # maxent trains on the same Gymnasium env with its terminations; imitation refuses
        # episodes of different lengths (Hopper, Walker2d, Ant terminate) unless allowed.
        # HalfCheetah and Swimmer always run 1000 steps, so this changes nothing there.
        allow_variable_horizon=True,
    )
    return trainer, gen_settings


def args_lr(gen):
    lr = gen.learning_rate
    return lr if isinstance(lr, (int, float)) else "schedule"


def chunk_plan(total_rounds, round_steps, eval_every):
    """Cumulative round counts to evaluate after: the boundary closest to each multiple of
    eval_every, then the last round."""
    plan = []
    k = 1
    while True:
        r = min(total_rounds, max(1, round(k * eval_every / round_steps)))
        if not plan or r > plan[-1]:
            plan.append(r)
        if r >= total_rounds:
            return plan
        k += 1


def main():
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--demos", help="maxent-demos-v1 safetensors file")
    p.add_argument("--env", help="Gymnasium id (default: the demos' `env` metadata)")
    p.add_argument("--steps", type=int, default=300_000, help="env steps to train for")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eval-every", type=int, default=25_000)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--eval-seed", type=int, default=None,
                   help="reset seed of evaluation episode 0 (default: seed + 1,000,003)")
    p.add_argument("--gen", choices=["ppo", "sac"], default="ppo", help="generator RL algorithm")
    p.add_argument("--expert-return", type=float, default=None,
                   help="default: the demos' mean episode return")
    p.add_argument("--random-return", type=float, default=None,
                   help="default: uniform random actions on the evaluation episodes")
    p.add_argument("--out", help="append the JSON lines here too")
    p.add_argument("--hp", choices=sorted(TUNED), default=None,
                   help="which tuned file to take (default: by env name)")
    p.add_argument("--n-envs", type=int, default=None,
                   help=f"training envs (default {NUM_VEC} for ppo, 1 for sac)")
    p.add_argument("--parallel", action="store_true",
                   help="step the training envs in subprocesses (SubprocVecEnv)")
    p.add_argument("--demo-batch-size", type=int, default=None, help="override the tuned value")
    p.add_argument("--n-disc-updates", type=int, default=None, help="per round; override")
    p.add_argument("--gen-replay-capacity", type=int, default=None, help="override")
    p.add_argument("--round-steps", type=int, default=None,
                   help=f"sac only: env steps per AIRL round (gen_train_timesteps, default "
                        f"{SAC_ROUND}); with ppo a round is one rollout, n_envs * n_steps")
    p.add_argument("--learning-starts", type=int, default=SAC_LEARNING_STARTS, help="sac only")
    p.add_argument("--log-dir", default=None,
                   help="imitation's CSV logs (default: a folder beside --out, else /tmp)")
    p.add_argument("--check-imports", action="store_true",
                   help="import everything this needs, print the versions and exit")
    args = p.parse_args()

    _import_imitation()
    if args.check_imports:
        import mujoco
        print(json.dumps({"imitation": imitation_version, "stable_baselines3": sb3.__version__,
                          "gymnasium": gym.__version__, "torch": torch.__version__,
                          "numpy": np.__version__, "mujoco": mujoco.__version__}))
        return
    if not args.demos:
        p.error("--demos is required")
    if args.steps <= 0 or args.eval_every <= 0 or args.eval_episodes <= 0:
        p.error("--steps, --eval-every and --eval-episodes must be positive")
    if args.round_steps is not None and (args.gen != "sac" or args.round_steps <= 0):
        p.error("--round-steps is for --gen sac, and positive")

    t0 = time.time()
    d, ends, ep_returns, meta = load_demos(args.demos)
    env_id = args.env or meta.get("env")
    if not env_id:
        sys.exit("no --env and the demos name no env")
    if meta.get("env") and meta["env"] != env_id:
        log(f"warning: the demos were recorded on {meta['env']}, training on {env_id}")
    hp_name = args.hp or family_of(env_id)
    if hp_name is None:
        sys.exit(f"no tuned imitation AIRL setting for {env_id}: pass --hp {sorted(TUNED)}")
    hp = TUNED[hp_name]
    args.env = env_id
    seed_base = args.seed + EVAL_SEED_OFFSET if args.eval_seed is None else args.eval_seed
    if args.log_dir is None:
        base = os.path.dirname(os.path.abspath(args.out)) if args.out else "/tmp"
        args.log_dir = os.path.join(base, f"imitation-airl-{args.gen}-{env_id}-s{args.seed}")

    expert = args.expert_return
    if expert is None:
        expert = float(np.mean(ep_returns))
        log(f"expert return {expert:.1f}: mean of the demos' {len(ep_returns)} episodes")
    random_ret = args.random_return
    if random_ret is None:
        random_ret = evaluate_random(env_id, args.eval_episodes, seed_base)[0]
        log(f"random return {random_ret:.1f}: uniform actions on the {args.eval_episodes} "
            f"evaluation episodes")

    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    n_envs = args.n_envs or (NUM_VEC if args.gen == "ppo" else 1)
    venv = util.make_vec_env(env_id, rng=np.random.default_rng(args.seed), n_envs=n_envs,
                             parallel=args.parallel)
    args.transitions = make_transitions(d, ends, venv)
    if args.demo_batch_size is None:
        args.demo_batch_size = hp["demo_batch_size"]
        if args.demo_batch_size > len(args.transitions):
            log(f"warning: the tuned demo_batch_size {args.demo_batch_size} exceeds the "
                f"{len(args.transitions)} demo transitions; using {len(args.transitions)}")
            args.demo_batch_size = len(args.transitions)
    if args.n_disc_updates is None:
        args.n_disc_updates = hp["n_disc_updates_per_round"]
        if args.gen == "sac":
            rs = args.round_steps or SAC_ROUND
            args.n_disc_updates = max(1, round(hp["n_disc_updates_per_round"] * rs
                                               / hp["rl_batch_size"]))
    if args.gen_replay_capacity is None and args.gen == "ppo":
        args.gen_replay_capacity = hp["gen_replay_buffer_capacity"]
    # (sac: None = one round, imitation's default)

    trainer, gen_settings = build(args, hp, venv)
    round_steps = trainer.gen_train_timesteps
    total_rounds = max(1, round(args.steps / round_steps))
    plan = chunk_plan(total_rounds, round_steps, args.eval_every)
    settings = dict(
        imitation=imitation_version, stable_baselines3=sb3.__version__,
        gymnasium=gym.__version__, torch=torch.__version__, torch_threads=torch.get_num_threads(),
        env=env_id, seed=args.seed, gen=args.gen, hp=f"{TUNED_DIR}/airl_seals_{hp_name}_best_hp_eval.json",
        demos=args.demos, demo_transitions=len(args.transitions), demo_episodes=len(ep_returns),
        demo_batch_size=args.demo_batch_size, n_disc_updates_per_round=args.n_disc_updates,
        gen_replay_buffer_capacity=trainer._gen_replay_buffer.capacity,
        round_steps=round_steps, rounds=total_rounds, env_steps=total_rounds * round_steps,
        n_envs=n_envs, parallel=args.parallel, generator=gen_settings,
        reward_net="NormalizedRewardNet(BasicShapedRewardNet(normalize_input_layer=RunningNorm), "
                   "RunningNorm)",
        eval_seeds=f"{seed_base}..{seed_base + args.eval_episodes - 1}",
        expert_return=expert, random_return=random_ret, log_dir=args.log_dir)
    log("settings " + json.dumps(settings))

    out = open(args.out, "a") if args.out else None
    eval_s = 0.0
    done_rounds = 0
    for target in plan:
        n = target - done_rounds
        trainer.train(n * round_steps)
        done_rounds = target
        step = done_rounds * round_steps
        if trainer.gen_algo.num_timesteps != step:
            log(f"note: the generator counts {trainer.gen_algo.num_timesteps} env steps, "
                f"the rounds {step}")
        te = time.time()
        mean, std, length = evaluate_policy(trainer.gen_algo, env_id, args.eval_episodes,
                                            seed_base)
        eval_s += time.time() - te
        norm = (mean - random_ret) / (expert - random_ret) if expert != random_ret else None
        wall = time.time() - t0
        line = {"system": "imitation-airl", "kind": "eval", "gen": args.gen, "env": env_id,
                "seed": args.seed, "step": step, "return_mean": mean, "return_std": std,
                "length_mean": length,
                "normalized": None if norm is None or not math.isfinite(norm) else norm,
                "expert_return": expert, "random_return": random_ret,
                "wall_s": wall, "train_s": wall - eval_s, "final": done_rounds == total_rounds,
                "hp": f"airl_seals_{hp_name}_best_hp_eval.json"}
        print(json.dumps(line), flush=True)
        if out:
            out.write(json.dumps(line) + "\n")
            out.flush()
        log(f"{env_id} {args.gen} seed {args.seed} step {step}: {mean:.1f} ± {std:.1f} "
            f"(normalized {norm if norm is None else round(norm, 3)}, {wall:.0f} s)")
    if out:
        out.close()
    venv.close()


if __name__ == "__main__":
    main()
