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
# TRANSFER=1: after each IRL run, a fresh SAC on its frozen reward (`maxent train --reward`,
# $STEPS steps, seed S+10, the true reward hidden), scored with the IRL run's normalization;
# TRANSFER=only does just that for IRL runs already in $OUT. EXPERT_CMD=train makes the expert
# with `maxent train` instead of `up --actors 2`.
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
transfer=${TRANSFER:-0}
expert_cmd=${EXPERT_CMD:-up}
read -r -a extra <<< "${EXTRA:-}"
mkdir -p "$out"

for env in $envs; do
  dir="$out/$env"
  mkdir -p "$dir"
  if [ ! -f "$dir/demos.safetensors" ]; then
    t0=$(date +%s)
    if [ "$expert_cmd" = train ]; then
      expert=$($bin train --env "gym:$env" --steps "$expert_steps" --seed 0 --json \
        --out "$dir/expert" | tail -n1)
      ckpt="$dir/expert"
    else
      expert=$($bin up --env "gym:$env" --actors 2 --steps "$expert_steps" --seed 0 --json \
        --out "$dir/expert" | tail -n1)
      ckpt="$dir/expert/learner"
    fi
    echo "{\"expert\": \"$env\", \"cmd\": \"$expert_cmd\", \"steps\": $expert_steps, \"seed\": 0, \"wall_s\": $(( $(date +%s) - t0 )), \"summary\": $expert}" \
      | tee -a "$out/results.jsonl"
    $bin demos record --checkpoint "$ckpt" --env "gym:$env" --episodes "$episodes" \
      --seed 7 --json --out "$dir/demos.safetensors" | tail -n1 | tee -a "$out/results.jsonl"
  fi
  echo "[irl-mujoco] $env demos sha256 $(sha256sum "$dir/demos.safetensors" | cut -d' ' -f1)" >&2
  for seed in $seeds; do
    run="$dir/irl-$tag-s$seed"
    if [ "$transfer" != only ]; then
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
    fi
    if [ "$transfer" != 0 ]; then
      rm -rf "$run-transfer"
      t0=$(date +%s)
      t=$($bin train --env "gym:$env" --steps "$steps" --seed $((seed + 10)) --json \
        --reward "$run/reward/reward.safetensors" --out "$run-transfer" | tail -n1)
      wall=$(( $(date +%s) - t0 ))
      python3 - "$t" "$run" "$env" "$seed" "$tag" "$wall" <<'PYEOF' | tee -a "$out/results.jsonl"
import json, os, sys
t, run, env, seed, tag, wall = sys.argv[1:]
t = json.loads(t)
# The IRL run's normalization: its line in results.jsonl (the last one for this seed and tag).
irl = None
for l in open(os.path.join(os.path.dirname(os.path.dirname(run)), "results.jsonl")):
    r = json.loads(l)
    if r.get("irl") == env and r.get("tag") == tag and r.get("seed") == int(seed):
        irl = r
exp, rnd = irl["expert_return"], irl["random_return"]
norm = lambda m: round((m - rnd) / (exp - rnd), 3)
curve = []
path = os.path.join(run + "-transfer", "metrics.jsonl")
for l in open(path) if os.path.exists(path) else []:
    r = json.loads(l)
    if r.get("kind") == "eval":
        curve.append({"step": r.get("step"), "normalized": norm(r["eval_return_mean"])})
print(json.dumps({"transfer": env, "tag": tag, "reward_of_seed": int(seed),
                  "seed": int(seed) + 10, "wall_s": int(wall),
                  "eval_return_mean": t.get("eval_return_mean"),
                  "normalized_return": norm(t["eval_return_mean"]), "curve": curve}))
PYEOF
    fi
  done
done
