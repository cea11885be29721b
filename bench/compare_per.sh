#!/usr/bin/env bash
# Prioritized against uniform replay, side by side (issue 15): `maxent train` with and without
# `--prioritized` for seeds 0, 1, 2 on Pendulum-v1 (20k steps) and CartPole-v1 (discrete SAC,
# 10k steps), every other setting from the env's preset. Prints each run's eval curve (mean eval
# return at every eval, from its metrics.jsonl) and a table of the final evals, mean over seeds.
#
#   bash bench/compare_per.sh                  # builds the release binary first
#   BIN=/tmp/maxent OUT=runs/per bash bench/compare_per.sh
#   ENVS="Pendulum-v1:20000" SEEDS="0" bash bench/compare_per.sh
#
# About 50 minutes on 2 cores. The runs are sequential and bit-reproducible per machine.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -z "${BIN:-}" ]; then
  cargo build --release --bin maxent
  BIN=target/release/maxent
fi
out=${OUT:-runs/compare-per}
envs=${ENVS:-"Pendulum-v1:20000 CartPole-v1:10000"}
seeds=${SEEDS:-"0 1 2"}
mkdir -p "$out"
for spec in $envs; do
  env=${spec%%:*}
  steps=${spec##*:}
  for seed in $seeds; do
    for mode in uniform prioritized; do
      dir="$out/$env-$mode-s$seed"
      if [ -f "$dir/summary.json" ]; then
        continue
      fi
      flag=()
      [ "$mode" = prioritized ] && flag=(--prioritized)
      echo "== $env $mode seed $seed ($steps steps)" >&2
      rm -rf "$dir"
      "$BIN" train --env "$env" --steps "$steps" --seed "$seed" "${flag[@]}" --json \
        --out "$dir" | tail -n1 >"$dir.summary.tmp"
      mv "$dir.summary.tmp" "$dir/summary.json"
    done
  done
done
python3 - "$out" "$envs" "$seeds" <<'EOF'
import json, os, sys
out, envs, seeds = sys.argv[1], sys.argv[2].split(), sys.argv[3].split()
def curve(d):
    pts = []
    with open(os.path.join(d, "metrics.jsonl")) as f:
        for line in f:
            r = json.loads(line)
            if r.get("kind") == "eval":
                pts.append((r["step"], r["eval_return_mean"]))
    return pts
print("eval curves (step: mean eval return)")
finals = {}
for spec in envs:
    env = spec.split(":")[0]
    for mode in ("uniform", "prioritized"):
        for s in seeds:
            d = os.path.join(out, f"{env}-{mode}-s{s}")
            pts = curve(d)
            print(f"{env:>12} {mode:>11} s{s}: " + " ".join(f"{st // 1000}k:{r:.0f}" for st, r in pts))
            summ = json.load(open(os.path.join(d, "summary.json")))
            finals.setdefault((env, mode), []).append(summ["eval_return_mean"])
print()
print("| env | sampler | final eval per seed | mean |")
print("|---|---|---|---|")
for (env, mode), v in finals.items():
    print(f"| {env} | {mode} | {' / '.join(f'{x:.1f}' for x in v)} | {sum(v) / len(v):.1f} |")
EOF
