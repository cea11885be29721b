#!/usr/bin/env bash
# The full-length inverse-RL check on Pendulum-v1 (issue: MaxEnt IRL, continuous part):
#   1. an expert: `maxent train --steps 20000 --seed 0`;
#   2. 25 deterministic demo episodes from it: `maxent demos record --episodes 25 --seed 7`;
#   3. for seeds 1, 2, 3: an IRL run from scratch with the true reward hidden,
#      `maxent up --irl DEMOS --actors 2 --steps $STEPS` (default 30000; the bar allows 100k),
#      scored under the true reward as (eval − random) / (expert − random).
# Bar: normalized return ≥ 0.8 for at least 2 of the 3 seeds. Prints one JSON line per IRL run
# and a PASS/FAIL line; exits non-zero on FAIL. About 20 minutes on 2 cores.
# FORM=logit runs the discriminator without the policy term (default: airl). By default `up`'s
# own settings run (AIRL's shaping term on, a recency window of 10000); SHAPING=0 or 1 sets
# `up --irl-shaping false|true`, RECENT=N `up --irl-recent N` (0: the whole history).
# TRANSFER=1 then trains a fresh SAC on each run's
# frozen reward (`maxent train --reward`, 20k steps, seed 0) and scores it on the true reward
# with the same normalization; its bar is 0.8 for 2 of the 3 rewards.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -z "${BIN:-}" ]; then
  cargo build --release -p maxent-cli
fi
bin=${BIN:-target/release/maxent}
out=${OUT:-runs/irl-pendulum}
steps=${STEPS:-30000}
form=${FORM:-airl}
shaping=()
tag=$form
case "${SHAPING:-}" in
  1) shaping=(--irl-shaping true); tag=$form-shaped ;;
  0) shaping=(--irl-shaping false); tag=$form-unshaped ;;
  "") ;;
  *) echo "SHAPING must be 0 or 1" >&2; exit 2 ;;
esac
if [ -n "${RECENT:-}" ]; then
  shaping+=(--irl-recent "$RECENT")
  tag=$tag-recent$RECENT
fi
mkdir -p "$out"
if [ ! -f "$out/demos.safetensors" ]; then
  $bin train --env Pendulum-v1 --steps 20000 --seed 0 --json --out "$out/expert" | tail -n1
  $bin demos record --checkpoint "$out/expert" --episodes 25 --seed 7 --out "$out/demos.safetensors"
fi
passed=0
transferred=0
for seed in 1 2 3; do
  run="$out/irl-$tag-s$seed"
  line=$($bin up --env Pendulum-v1 --irl "$out/demos.safetensors" --irl-form "$form" "${shaping[@]}" \
    --actors 2 --steps "$steps" --seed "$seed" --json --out "$run" | tail -n1)
  echo "$line"
  if python3 -c 'import json,sys; sys.exit(0 if json.loads(sys.argv[1])["irl"]["normalized_return"] >= 0.8 else 1)' "$line"; then
    passed=$((passed + 1))
  fi
  if [ "${TRANSFER:-0}" = 1 ]; then
    rm -rf "$run-transfer"
    t=$($bin train --env Pendulum-v1 --steps 20000 --seed 0 --json \
      --reward "$run/reward/reward.safetensors" --out "$run-transfer" | tail -n1)
    score=$(python3 -c 'import json,sys; u=json.loads(sys.argv[1])["irl"]; t=json.loads(sys.argv[2])
print(round((t["eval_return_mean"] - u["random_return"]) / (u["expert_return"] - u["random_return"]), 3))' "$line" "$t")
    echo "{\"transfer_of\": \"$run\", \"eval_return_mean\": $(python3 -c 'import json,sys; print(json.loads(sys.argv[1])["eval_return_mean"])' "$t"), \"normalized_return\": $score}"
    if python3 -c 'import sys; sys.exit(0 if float(sys.argv[1]) >= 0.8 else 1)' "$score"; then
      transferred=$((transferred + 1))
    fi
  fi
done
if [ "${TRANSFER:-0}" = 1 ]; then
  echo "transfer: $transferred of 3 rewards taught a fresh SAC to a normalized return of 0.8"
fi
if [ "$passed" -ge 2 ]; then
  echo "PASS: $passed of 3 seeds reached a normalized return of 0.8 within $steps env steps"
else
  echo "FAIL: $passed of 3 seeds reached a normalized return of 0.8 within $steps env steps"
  exit 1
fi
