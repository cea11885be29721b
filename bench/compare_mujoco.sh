#!/usr/bin/env bash
# Learning side by side on MuJoCo: Stable-Baselines3 SAC against `maxent up --env gym:ENV
# --actors 2`, the same env steps, seeds and hyperparameters (rl-baselines3-zoo's SAC entry:
# learning_starts 10000, SB3's defaults otherwise; maxent's embedded preset for the id is the
# same), evaluated every EVAL_EVERY env steps with 10 deterministic episodes reset from the same
# fixed seeds (seed + 1,000,003 + i). Runs one at a time, so each has the machine to itself.
#
# Run from the repository root (hours: HalfCheetah-v5 at 100k steps is ~30 min per run here):
#   bash bench/compare_mujoco.sh > mujoco.jsonl
# Knobs (environment): ENVS ("HalfCheetah-v5 Hopper-v5"), SEEDS ("0 1 2"), STEPS (100000),
#   EVAL_EVERY (25000), SYSTEMS ("maxent sb3"), ACTORS (2), MAXENT (target/release/maxent),
#   OUT (runs/compare-mujoco).
#
# stdout: one JSON line per evaluation ({"system", "env", "seed", "step", "eval_return_mean",
# "wall_s"}), one per finished run ({"kind": "run", "wall_s"}), then per env and system the
# mean over seeds at each evaluated step and the mean wall-clock ({"kind": "summary"}).
# bench/venv.sh makes bench/.venv (torch, SB3, gymnasium, mujoco); maxent's env hosts use
# clients/python/.venv (clients/python/setup-venv.sh, run here if missing).
set -euo pipefail
cd "$(dirname "$0")/.."
ENVS="${ENVS:-HalfCheetah-v5 Hopper-v5}"
SEEDS="${SEEDS:-0 1 2}"
STEPS="${STEPS:-100000}"
EVAL_EVERY="${EVAL_EVERY:-25000}"
SYSTEMS="${SYSTEMS:-maxent sb3}"
ACTORS="${ACTORS:-2}"
MAXENT="${MAXENT:-target/release/maxent}"
OUT="${OUT:-runs/compare-mujoco}"
log() { echo "[compare_mujoco] $*" >&2; }

source bench/venv.sh
bash clients/python/setup-venv.sh
export MAXENT_PYTHON="$PWD/clients/python/.venv/bin/python"
[ -x "$MAXENT" ] || cargo build --release -p maxent-cli >&2
mkdir -p "$OUT"
grep -m1 '^flags' /proc/cpuinfo | grep -o -w 'avx\|avx2\|fma\|avx512f' | sort -u | tr '\n' ' ' | sed 's/^/[compare_mujoco] cpu flags: /' >&2; echo >&2

RESULTS="$OUT/results.jsonl"
: > "$RESULTS"
for env in $ENVS; do
  for seed in $SEEDS; do
    for sys in $SYSTEMS; do
      t0=$(date +%s.%N)
      case "$sys" in
        maxent)
          dir="$OUT/maxent-$env-s$seed"
          rm -rf "$dir"
          log "maxent up --env gym:$env --actors $ACTORS --steps $STEPS --seed $seed"
          "$MAXENT" up --env "gym:$env" --actors "$ACTORS" --steps "$STEPS" --seed "$seed" \
            --eval-every "$EVAL_EVERY" --out "$dir" --json > "$dir.summary.json" 2> "$dir.log"
          # The learner's evaluations: env steps from replay, wall from the learner's start.
          "$PY" - "$dir" "$env" "$seed" <<'PYEOF' | tee -a "$RESULTS"
import glob, json, sys
d, env, seed = sys.argv[1], sys.argv[2], int(sys.argv[3])
for path in glob.glob(f"{d}/**/metrics.jsonl", recursive=True):
    for line in open(path):
        r = json.loads(line)
        if r.get("kind") == "eval":
            print(json.dumps({"system": "maxent", "kind": "eval", "env": env, "seed": seed,
                              "step": r["step"], "eval_return_mean": r["eval_return_mean"],
                              "eval_return_std": r.get("eval_return_std"),
                              "wall_s": r.get("wall_s")}))
PYEOF
          ;;
        sb3)
          log "sb3 SAC $env --steps $STEPS --seed $seed"
          OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 "$PY" bench/sb3_mujoco.py --env "$env" \
            --steps "$STEPS" --seed "$seed" --eval-every "$EVAL_EVERY" | tee -a "$RESULTS"
          ;;
      esac
      wall=$(echo "$(date +%s.%N) - $t0" | bc)
      echo "{\"system\": \"$sys\", \"kind\": \"run\", \"env\": \"$env\", \"seed\": $seed, \"wall_s\": $wall}" | tee -a "$RESULTS"
    done
  done
done

"$PY" - "$RESULTS" "$EVAL_EVERY" <<'PYEOF'
import json, statistics, sys
from collections import defaultdict
rows = [json.loads(l) for l in open(sys.argv[1])]
every = int(sys.argv[2])
evals, walls = defaultdict(list), defaultdict(list)
for r in rows:
    key = (r["env"], r["system"])
    if r["kind"] == "eval":
        # maxent's evaluations fall within a few steps of the multiples: round to them.
        step = round(r["step"] / every) * every
        evals[key + (step,)].append(r["eval_return_mean"])
    elif r["kind"] == "run":
        walls[key].append(r["wall_s"])
for (env, system), w in sorted(walls.items()):
    steps = sorted(s for (e, sy, s) in evals if (e, sy) == (env, system))
    print(json.dumps({"kind": "summary", "env": env, "system": system,
                      "seeds": len(w), "wall_s_mean": statistics.mean(w),
                      "eval_return_mean": {str(s): statistics.mean(evals[(env, system, s)]) for s in steps},
                      "eval_returns": {str(s): evals[(env, system, s)] for s in steps}}))
PYEOF
