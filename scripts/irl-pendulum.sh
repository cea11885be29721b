#!/usr/bin/env bash
# Inverse RL on Pendulum-v1, robustness (issue: IRL on MuJoCo, its Pendulum bar):
#   for each demo set and each seed in $SEEDS (default 1-5): `maxent up --env Pendulum-v1 --irl
#   DEMOS --actors 2 --steps $STEPS` (default 30000) from scratch with the true reward hidden,
#   then a fresh SAC on its frozen reward (`maxent train --reward`, 20k steps, seed S+10).
#   Scored on the true reward as (eval − random) / (expert − random): the expert's score from the
#   demos, the random one measured by `up` on the same evaluation seeds.
# Demo sets: DEMOS (default: the repository's tests/data/pendulum-expert-demos.safetensors) and,
# with SECOND=1 (the default), a second set from another expert, made here from fixed seeds
# (`train --steps 20000 --seed 5`, then 25 deterministic episodes, `demos record --seed 7`).
# REPO=0 leaves the first set out.
# Bar per demo set: every seed's final normalized return >= 0.9, no evaluation after the first
# one >= 0.9 below 0.7, and transfer >= 0.8 for at least 4 of the 5 rewards.
# One JSON line per run goes to stdout and $OUT/results.jsonl as it finishes; then a PASS/FAIL
# line per demo set (exit 1 on any FAIL). About 3 minutes a seed on 2 cores.
#   EXTRA="--irl-grad-penalty 0" TAG=nogp bash scripts/irl-pendulum.sh   # other up --irl flags
set -euo pipefail
cd "$(dirname "$0")/.."
if [ -z "${BIN:-}" ]; then
  cargo build --release -p maxent-cli
fi
bin=${BIN:-target/release/maxent}
out=${OUT:-runs/irl-pendulum}
steps=${STEPS:-30000}
seeds=${SEEDS:-1 2 3 4 5}
tag=${TAG:-default}
read -r -a extra <<< "${EXTRA:-}"
mkdir -p "$out"
sets=()
if [ "${REPO:-1}" = 1 ]; then
  sets+=("repo:${DEMOS:-tests/data/pendulum-expert-demos.safetensors}")
fi
if [ "${SECOND:-1}" = 1 ]; then
  if [ ! -f "$out/second/demos.safetensors" ]; then
    mkdir -p "$out/second"
    $bin train --env Pendulum-v1 --steps 20000 --seed 5 --json --out "$out/second/expert" | tail -n1
    $bin demos record --checkpoint "$out/second/expert" --env Pendulum-v1 --episodes 25 --seed 7 \
      --json --out "$out/second/demos.safetensors" | tail -n1
  fi
  sets+=("second:$out/second/demos.safetensors")
fi
failed=0
for set in "${sets[@]}"; do
  name=${set%%:*}
  demos=${set#*:}
  echo "[irl-pendulum] demos $name: $demos sha256 $(sha256sum "$demos" | cut -d' ' -f1)" >&2
  lines=()
  for seed in $seeds; do
    run="$out/$name-$tag-s$seed"
    rm -rf "$run" "$run-transfer"
    line=$($bin up --env Pendulum-v1 --irl "$demos" "${extra[@]}" --actors 2 --steps "$steps" \
      --seed "$seed" --json --out "$run" | tail -n1)
    t=$($bin train --env Pendulum-v1 --steps 20000 --seed $((seed + 10)) --json \
      --reward "$run/reward/reward.safetensors" --out "$run-transfer" | tail -n1)
    corr=$(python3 scripts/reward-correlation.py "$run/reward/reward.safetensors" "$demos" \
      2>/dev/null | tail -n1 || echo null)
    rec=$(python3 - "$line" "$t" "$run" "$name" "$seed" "$tag" "${corr:-null}" <<'PYEOF'
import json, os, sys
line, t, run, name, seed, tag, corr = sys.argv[1:]
s, t = json.loads(line), json.loads(t)
irl = s["irl"]
exp, rnd = irl["expert_return"], irl["random_return"]
norm = lambda m: round((m - rnd) / (exp - rnd), 3)
curve = [norm(json.loads(l)["eval_return_mean"])
         for l in open(os.path.join(run, "learner", "metrics.jsonl"))
         if json.loads(l).get("kind") == "eval"]
first = next((i for i, v in enumerate(curve) if v >= 0.9), None)
after = curve[first + 1:] if first is not None else []
print(json.dumps({"irl": "Pendulum-v1", "demos": name, "tag": tag, "seed": int(seed),
                  "normalized_return": norm(s["eval_return_mean"]), "curve": curve,
                  "min_after_first_0.9": min(after) if after else None,
                  "transfer_seed": int(seed) + 10,
                  "transfer_normalized": norm(t["eval_return_mean"]),
                  "reward_correlation": json.loads(corr)}))
PYEOF
)
    echo "$rec" | tee -a "$out/results.jsonl"
    lines+=("$rec")
  done
  if python3 - "${lines[@]}" <<'PYEOF'
import json, sys
rs = [json.loads(a) for a in sys.argv[1:]]
final = all(r["normalized_return"] >= 0.9 for r in rs)
held = all(r["min_after_first_0.9"] is None or r["min_after_first_0.9"] >= 0.7 for r in rs)
ok_t = sum(r["transfer_normalized"] >= 0.8 for r in rs)
need = len(rs) - 1 if len(rs) > 1 else 1
ok = final and held and ok_t >= need
print(f"{'PASS' if ok else 'FAIL'} demos {rs[0]['demos']}: finals "
      f"{[r['normalized_return'] for r in rs]} (all >= 0.9: {final}), lowest after the first 0.9 "
      f"{[r['min_after_first_0.9'] for r in rs]} (none < 0.7: {held}), transfers "
      f"{[r['transfer_normalized'] for r in rs]} ({ok_t} of {len(rs)} >= 0.8, need {need})")
sys.exit(0 if ok else 1)
PYEOF
  then :; else failed=1; fi
done
exit $failed
