#!/usr/bin/env bash
# The full-length learning runs behind the CI's short checks (about 30 minutes on 2 cores):
# Pendulum-v1 20k steps for seeds 0, 1, 2 (bar: eval ≥ −200 each), CartPole-v1 with discrete
# SAC 50k steps (bar: ≥ 400), MountainCarContinuous-v0 50k steps for seeds 0, 1, 2 with its
# preset's pink noise (bar: ≥ 90 each; measured 95.1, 96.3, 95.7), and the
# cluster: `maxent up --actors 4 --steps 20000` on Pendulum-v1, seed 0 (bar: ≥ −200).
# Prints one JSON summary line per run and exits non-zero if a bar is missed.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p maxent-cli
bin=target/release/maxent
out=${OUT:-runs/full}
mkdir -p "$out"
fail=0
check() { # name, json line, bar
  local r
  r=$(python3 -c 'import json,sys; print(json.loads(sys.argv[1])["eval_return_mean"])' "$2")
  if python3 -c 'import sys; sys.exit(0 if float(sys.argv[1]) >= float(sys.argv[2]) else 1)' "$r" "$3"; then
    echo "PASS $1: $r >= $3"
  else
    echo "FAIL $1: $r < $3"; fail=1
  fi
}
for seed in 0 1 2; do
  line=$($bin train --env Pendulum-v1 --steps 20000 --seed "$seed" --json --out "$out/pendulum-s$seed" | tail -n1)
  echo "$line"; check "Pendulum-v1 seed $seed" "$line" -200
done
line=$($bin up --env Pendulum-v1 --actors 4 --steps 20000 --seed 0 --json --out "$out/up-pendulum-s0" | tail -n1)
echo "$line"; check "up Pendulum-v1 4 actors seed 0" "$line" -200
line=$($bin train --env CartPole-v1 --steps 50000 --seed 0 --json --out "$out/cartpole-s0" | tail -n1)
echo "$line"; check "CartPole-v1 seed 0" "$line" 400
for seed in 0 1 2; do
  line=$($bin train --env MountainCarContinuous-v0 --steps 50000 --seed "$seed" --json --out "$out/mountaincar-s$seed" | tail -n1)
  echo "$line"; check "MountainCarContinuous-v0 seed $seed" "$line" 90
done
exit $fail
