#!/usr/bin/env bash
# The full-length inverse-RL check on Pendulum-v1 (issue: MaxEnt IRL, continuous part):
#   1. an expert: `maxent train --steps 20000 --seed 0`;
#   2. 25 deterministic demo episodes from it: `maxent demos record --episodes 25 --seed 7`;
#   3. for seeds 1, 2, 3: an IRL run from scratch with the true reward hidden,
#      `maxent up --irl DEMOS --actors 2 --steps $STEPS` (default 30000; the bar allows 100k),
#      scored under the true reward as (eval − random) / (expert − random).
# Bar: normalized return ≥ 0.8 for at least 2 of the 3 seeds. Prints one JSON line per IRL run
# and a PASS/FAIL line; exits non-zero on FAIL. About 20 minutes on 2 cores.
# FORM=logit runs the discriminator without the policy term (default: airl).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p maxent-cli
bin=target/release/maxent
out=${OUT:-runs/irl-pendulum}
steps=${STEPS:-30000}
form=${FORM:-airl}
mkdir -p "$out"
if [ ! -f "$out/demos.safetensors" ]; then
  $bin train --env Pendulum-v1 --steps 20000 --seed 0 --json --out "$out/expert" | tail -n1
  $bin demos record --checkpoint "$out/expert" --episodes 25 --seed 7 --out "$out/demos.safetensors"
fi
passed=0
for seed in 1 2 3; do
  line=$($bin up --env Pendulum-v1 --irl "$out/demos.safetensors" --irl-form "$form" \
    --actors 2 --steps "$steps" --seed "$seed" --json --out "$out/irl-$form-s$seed" | tail -n1)
  echo "$line"
  if python3 -c 'import json,sys; sys.exit(0 if json.loads(sys.argv[1])["irl"]["normalized_return"] >= 0.8 else 1)' "$line"; then
    passed=$((passed + 1))
  fi
done
if [ "$passed" -ge 2 ]; then
  echo "PASS: $passed of 3 seeds reached a normalized return of 0.8 within $steps env steps"
else
  echo "FAIL: $passed of 3 seeds reached a normalized return of 0.8 within $steps env steps"
  exit 1
fi
