#!/usr/bin/env bash
# Inverse RL on MuJoCo, end to end, from fixed seeds (issue: IRL on MuJoCo):
#   1. an expert per env: `maxent up --env gym:ENV --actors 2 --steps $EXPERT_STEPS --seed 0`
#      (the v5 preset), kept in $OUT/ENV/expert;
#   2. $EPISODES deterministic demo episodes from it: `maxent demos record --seed 7`, in
#      $OUT/ENV/demos.safetensors (its sha256 printed: regenerate and compare);
#   3. for each seed in $SEEDS: `maxent up --env gym:ENV --irl DEMOS --actors 2 --steps $STEPS`
#      from scratch with the true reward hidden, scored on the true reward as
#      (eval − random) / (expert − random), the expert's score from the demos and the random one
#      measured by `up` on the same evaluation seeds; with the eval curve and episode lengths.
# One JSON line per run goes to stdout and to $OUT/results.jsonl as it finishes, so an
# interrupted run keeps what it measured. Hours on 2 cores: run it alone.
#
#   ENVS="HalfCheetah-v5 Hopper-v5" EXPERT_STEPS=300000 STEPS=300000 SEEDS="1 2 3" \
#     bash scripts/irl-mujoco.sh
#   EXTRA="--irl-inputs state-action" TAG=sa bash scripts/irl-mujoco.sh   # other up --irl flags
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -z "${BIN:-}" ]; then
  cargo build --release -p maxent-cli
fi
bin=${BIN:-target/release/maxent}
out=${OUT:-runs/irl-mujoco}
envs=${ENVS:-HalfCheetah-v5}
expert_steps=${EXPERT_STEPS:-300000}
steps=${STEPS:-300000}
seeds=${SEEDS:-1 2 3}
episodes=${EPISODES:-10}
tag=${TAG:-default}
read -r -a extra <<< "${EXTRA:-}"
mkdir -p "$out"

for env in $envs; do
  dir="$out/$env"
  mkdir -p "$dir"
  if [ ! -f "$dir/demos.safetensors" ]; then
    t0=$(date +%s)
    expert=$($bin up --env "gym:$env" --actors 2 --steps "$expert_steps" --seed 0 --json \
      --out "$dir/expert" | tail -n1)
    echo "{\"expert\": \"$env\", \"steps\": $expert_steps, \"seed\": 0, \"wall_s\": $(( $(date +%s) - t0 )), \"summary\": $expert}" \
      | tee -a "$out/results.jsonl"
    $bin demos record --checkpoint "$dir/expert/learner" --env "gym:$env" --episodes "$episodes" \
      --seed 7 --json --out "$dir/demos.safetensors" | tail -n1 | tee -a "$out/results.jsonl"
  fi
  echo "[irl-mujoco] $env demos sha256 $(sha256sum "$dir/demos.safetensors" | cut -d' ' -f1)" >&2
  for seed in $seeds; do
    run="$dir/irl-$tag-s$seed"
    rm -rf "$run"
    t0=$(date +%s)
    line=$($bin up --env "gym:$env" --irl "$dir/demos.safetensors" "${extra[@]}" --actors 2 \
      --steps "$steps" --seed "$seed" --json --out "$run" | tail -n1)
    wall=$(( $(date +%s) - t0 ))
    corr=$(python3 scripts/reward-correlation.py "$run/reward/reward.safetensors" "$dir/demos.safetensors" \
      2>/dev/null | tail -n1 || echo null)
    python3 - "$line" "$run" "$env" "$seed" "$tag" "$wall" "${corr:-null}" <<'PYEOF' | tee -a "$out/results.jsonl"
import json, os, sys
line, run, env, seed, tag, wall, corr = sys.argv[1:]
s = json.loads(line)
irl = s.get("irl", {})
exp, rnd = irl.get("expert_return"), irl.get("random_return")
curve = []
path = os.path.join(run, "learner", "metrics.jsonl")
if os.path.exists(path):
    for l in open(path):
        r = json.loads(l)
        if r.get("kind") == "eval":
            m = r.get("eval_return_mean")
            norm = (m - rnd) / (exp - rnd) if None not in (m, exp, rnd) and exp != rnd else None
            curve.append({"step": r.get("step"), "return": m,
                          "normalized": None if norm is None else round(norm, 3),
                          "length": r.get("eval_length_mean")})
print(json.dumps({"irl": env, "tag": tag, "seed": int(seed), "wall_s": int(wall),
                  "normalized_return": irl.get("normalized_return"), "expert_return": exp,
                  "random_return": rnd, "eval_return_mean": s.get("eval_return_mean"),
                  "reward_correlation": json.loads(corr), "curve": curve}))
PYEOF
  done
done
