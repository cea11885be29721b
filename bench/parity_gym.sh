#!/usr/bin/env bash
# Parity: `maxent train --env gym:Pendulum-v1` (Gymnasium's Pendulum through a Python env host
# the run starts) against `maxent train --env Pendulum-v1` (the built-in one), same embedded
# preset (rl-zoo's: 20k steps, learning rate 1e-3), seeds 0, 1, 2, one after the other.
#
#   bash bench/parity_gym.sh              # STEPS (preset's), SEEDS ("0 1 2"), ENV (Pendulum-v1)
#
# stdout: one JSON line per run (train's --json summary plus "system"), then per system the mean
# and spread of the final evaluation (10 deterministic episodes) and the mean wall-clock.
set -euo pipefail
cd "$(dirname "$0")/.."
SEEDS="${SEEDS:-0 1 2}"
ENV="${ENV:-Pendulum-v1}"
MAXENT="${MAXENT:-target/release/maxent}"
OUT="${OUT:-runs/parity-gym}"
STEPS_ARGS=()
[ -n "${STEPS:-}" ] && STEPS_ARGS=(--steps "$STEPS")
bash clients/python/setup-venv.sh
export MAXENT_PYTHON="$PWD/clients/python/.venv/bin/python"
[ -x "$MAXENT" ] || cargo build --release -p maxent-cli >&2
mkdir -p "$OUT"
RESULTS="$OUT/results.jsonl"
: > "$RESULTS"
for seed in $SEEDS; do
  for env in "gym:$ENV" "$ENV"; do
    echo "[parity] $env seed $seed" >&2
    dir="$OUT/$(echo "$env" | tr ':' '_')-s$seed"
    rm -rf "$dir"
    "$MAXENT" train --env "$env" --seed "$seed" "${STEPS_ARGS[@]}" --out "$dir" --json 2> "$dir.log" \
      | tail -1 | python3 -c 'import json,sys; r=json.loads(sys.stdin.read()); r["system"]="remote" if r["env"].startswith("gym:") else "built-in"; print(json.dumps(r))' \
      | tee -a "$RESULTS"
  done
done
python3 - "$RESULTS" <<'PYEOF'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
for system in ("remote", "built-in"):
    rs = [r for r in rows if r["system"] == system]
    ev = [r["eval_return_mean"] for r in rs]
    print(json.dumps({"kind": "summary", "system": system, "seeds": [r["seed"] for r in rs],
                      "eval_return_mean": statistics.mean(ev),
                      "eval_return_stdev_over_seeds": statistics.pstdev(ev), "evals": ev,
                      "wall_s_mean": statistics.mean(r["wall_s"] for r in rs),
                      "updates_per_s_mean": statistics.mean(r["updates_per_s"] for r in rs)}))
PYEOF
