#!/usr/bin/env bash
# Check that the TensorBoard event files `maxent train` writes are read by TensorBoard itself:
# a short Pendulum-v1 run, then tensorboard's EventAccumulator loads the run directory and
# prints every scalar tag with its count and last value, and the eval scalars are compared with
# metrics.jsonl. Exits non-zero when the file does not load, holds no scalars, lacks a tag
# train always writes, or disagrees with metrics.jsonl.
# Run from anywhere:  bash bench/check_tensorboard.sh [STEPS]
# Sets up bench/.venv-tb (python3 -m venv; pip install tensorboard) on first use and builds
# target/release/maxent if missing (MAXENT=PATH to use another binary).
set -euo pipefail
cd "$(dirname "$0")/.."

STEPS="${1:-1500}"
VENV=bench/.venv-tb
if [ ! -x "$VENV/bin/python" ]; then
  echo "[tb] creating $VENV" >&2
  python3 -m venv "$VENV"
fi
PY="$VENV/bin/python"
if ! "$PY" -c 'import tensorboard' 2>/dev/null; then
  echo "[tb] installing tensorboard into $VENV" >&2
  "$VENV/bin/pip" install --disable-pip-version-check tensorboard >&2
fi

MAXENT="${MAXENT:-target/release/maxent}"
if [ ! -x "$MAXENT" ]; then
  echo "[tb] building $MAXENT" >&2
  cargo build --release -p maxent-cli >&2
fi

OUT="$(mktemp -d /tmp/tbcheck-XXXXXX)"
echo "[tb] maxent train --env Pendulum-v1 --steps $STEPS --out $OUT" >&2
"$MAXENT" train --env Pendulum-v1 --steps "$STEPS" --out "$OUT" 2>/dev/null

"$PY" - "$OUT" <<'EOF'
import glob, json, math, os, sys
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

out = sys.argv[1]
files = sorted(glob.glob(os.path.join(out, "events.out.tfevents.*")))
print(f"event files: {[os.path.basename(f) for f in files]}")
if not files:
    sys.exit("FAIL: no event file in " + out)

acc = EventAccumulator(out, size_guidance={"scalars": 0})
acc.Reload()
tags = acc.Tags()["scalars"]
if not tags:
    sys.exit("FAIL: no scalars in " + out)
print(f"{'tag':<22} {'count':>5} {'first step':>10} {'last step':>10} {'last value':>12}")
for tag in sorted(tags):
    ev = acc.Scalars(tag)
    print(f"{tag:<22} {len(ev):>5} {ev[0].step:>10} {ev[-1].step:>10} {ev[-1].value:>12.4g}")

problems = []
for tag in ["rollout/ep_rew_mean", "eval/mean_reward", "train/critic_loss",
            "train/actor_loss", "train/ent_coef", "time/fps"]:
    if tag not in tags:
        problems.append(f"missing tag {tag}")

# The eval scalars must be metrics.jsonl's eval records (as f32), step for step.
with open(os.path.join(out, "metrics.jsonl")) as f:
    evals = [r for r in map(json.loads, f) if r.get("kind") == "eval"]
if "eval/mean_reward" in tags:
    tb = [(e.step, e.value) for e in acc.Scalars("eval/mean_reward")]
    js = [(r["step"], r["eval_return_mean"]) for r in evals]
    same = len(tb) == len(js) and all(
        s1 == s2 and math.isclose(v1, v2, rel_tol=1e-6, abs_tol=1e-4)
        for (s1, v1), (s2, v2) in zip(tb, js))
    print(f"eval/mean_reward vs metrics.jsonl: {len(tb)} vs {len(js)} points, "
          f"{'identical' if same else 'DIFFERENT'}")
    if not same:
        problems.append(f"eval/mean_reward {tb} != metrics.jsonl {js}")

if problems:
    sys.exit("FAIL: " + "; ".join(problems))
print(f"OK: {len(tags)} scalar tags read back by TensorBoard from {out}")
EOF
