#!/usr/bin/env bash
# Compare SAC update throughput: Stable-Baselines3 (PyTorch, CPU) against `maxent bench sac`.
#
# Both run one SAC update per step at Pendulum-v1's dimensions (obs 3, action 1), batch 256,
# 256-256 actor and twin critics, sampling from a 10,000-transition replay buffer of random
# transitions, on one thread (torch.set_num_threads(1); RAYON_NUM_THREADS=1 for maxent).
# Windows alternate between the two systems (ROUNDS rounds of: SB3 window, maxent window) so
# both see the same machine state; each window is a fresh process with its own warm-up.
# Afterwards SB3 with 2 torch threads and maxent on 2 threads (its twin critics on two threads,
# and the overlapped update: the policy's gradient beside the critics') are measured once
# each, for reference only.
#
# Run from the repository root:
#   bash bench/compare_sb3.sh            # > results.jsonl to keep the JSON lines
# Last, what a user gets by default: `maxent train --env Pendulum-v1 --steps TRAIN_STEPS` with
# nothing set (the binary picks its threads, overlaps collection with updates, and runs the
# twin critics on two threads with the policy's gradient beside theirs where it may), its
# updates/s against SB3's best of 1 and 2 threads.
#
# Knobs (environment): ROUNDS (5), HIDDEN (256: the width of both hidden layers, for both
#   systems), SB3_STEPS (200 gradient steps per SB3 window),
#   MAXENT_UPDATES (200 updates per maxent window), MAXENT (path of the maxent binary),
#   TRAIN_STEPS (3000; 0 skips the train run; only at HIDDEN=256, the preset's width).
#
# stdout: one JSON line per system ("system": "sb3", "maxent", then the 2-thread references,
# then "maxent_train"), then {"sb3_updates_per_s": .., "maxent_updates_per_s": .., "ratio": ..}
# with the medians over all one-thread windows; ratio = maxent / sb3; and, with the train run,
# "train_updates_per_s" and "train_vs_sb3_best" (train / the better of SB3's 1- and 2-thread
# medians). Progress goes to stderr.
#
# First run: bench/venv.sh creates bench/.venv (python3 -m venv) and installs
# bench/requirements-sb3.txt with `pip install --no-deps` (see that file for why: the lightest
# torch install that imports from the registry we can reach, ~2.55 GB download, no triton).
# Reruns reuse the venv and reinstall only when the requirements file changed. Nothing outside
# bench/.venv is written; target/release/maxent is built with cargo if it is missing.
set -euo pipefail

cd "$(dirname "$0")/.."
ROUNDS="${ROUNDS:-5}"
SB3_STEPS="${SB3_STEPS:-200}"
MAXENT_UPDATES="${MAXENT_UPDATES:-200}"
HIDDEN="${HIDDEN:-256}"
MAXENT="${MAXENT:-target/release/maxent}"
TRAIN_STEPS="${TRAIN_STEPS:-3000}"
[ "$HIDDEN" = 256 ] || TRAIN_STEPS=0

log() { echo "[compare_sb3] $*" >&2; }

# --- 1. The Python environment (sets PY) ------------------------------------------------------
source bench/venv.sh

# --- 2. The maxent binary --------------------------------------------------------------------
if [ ! -x "$MAXENT" ]; then
  log "building $MAXENT"
  cargo build --release -p maxent-cli >&2
fi

# --- 3. Interleaved one-thread windows -------------------------------------------------------
sb3_window() { OMP_NUM_THREADS="$1" MKL_NUM_THREADS="$1" "$PY" bench/sb3_updates.py --threads "$1" --hidden "$HIDDEN" "${@:2}"; }
maxent_window() { RAYON_NUM_THREADS=1 "$MAXENT" bench sac --json --hidden "$HIDDEN" "$@"; }
rate() { "$PY" -c 'import json,sys; print(json.loads(sys.stdin.readline())["updates_per_s"])'; }

SB3_LINES=()
MAXENT_LINES=()
for r in $(seq 1 "$ROUNDS"); do
  line=$(sb3_window 1 --windows 1 --steps "$SB3_STEPS")
  SB3_LINES+=("$line")
  log "round $r/$ROUNDS  sb3:    $(rate <<<"$line") updates/s"
  line=$(maxent_window --one-thread --windows 1 --updates "$MAXENT_UPDATES")
  MAXENT_LINES+=("$line")
  log "round $r/$ROUNDS  maxent: $(rate <<<"$line") updates/s"
done

# --- 4. Two-thread references (once each) ----------------------------------------------------
log "reference: sb3 with 2 torch threads"
SB3_2T=$(sb3_window 2 --windows 3 --steps "$SB3_STEPS")
log "reference: maxent with the twin critics on 2 threads"
MAXENT_2T=$(maxent_window --windows 3 --updates "$MAXENT_UPDATES")

# --- 5. What `train` gives by default ------------------------------------------------------
TRAIN='{}'
if [ "$TRAIN_STEPS" -gt 0 ]; then
  log "maxent train --env Pendulum-v1 --steps $TRAIN_STEPS (defaults)"
  TRAIN_DIR=$(mktemp -d)
  trap 'rm -rf "$TRAIN_DIR"' EXIT
  TRAIN=$(env -u RAYON_NUM_THREADS "$MAXENT" train --env Pendulum-v1 --steps "$TRAIN_STEPS" \
    --seed 0 --eval-every "$TRAIN_STEPS" --eval-episodes 1 --out "$TRAIN_DIR/run" --json \
    2>/dev/null | tail -n 1)
fi

# --- 6. Summary ------------------------------------------------------------------------------
{
  printf 'SB3\t%s\n' "${SB3_LINES[@]}"
  printf 'MAXENT\t%s\n' "${MAXENT_LINES[@]}"
  printf 'SB3_2T\t%s\n' "$SB3_2T"
  printf 'MAXENT_2T\t%s\n' "$MAXENT_2T"
  printf 'TRAIN\t%s\n' "$TRAIN"
} | "$PY" -c '
import json, statistics, sys

runs = {}
for row in sys.stdin:
    tag, line = row.rstrip("\n").split("\t", 1)
    runs.setdefault(tag, []).append(json.loads(line))

def windows(tag, key="windows_updates_per_s"):
    return [w for run in runs[tag] for w in run[key]]

sb3 = windows("SB3")
mx = windows("MAXENT")
first = runs["SB3"][0]
print(json.dumps({"system": "sb3", "threads": 1, "windows_updates_per_s": sb3,
                  "updates_per_s": statistics.median(sb3), "sb3": first["sb3"],
                  "torch": first["torch"], "gymnasium": first["gymnasium"]}))
print(json.dumps({"system": "maxent", "threads": 1, "windows_updates_per_s": mx,
                  "updates_per_s": statistics.median(mx),
                  "gflops_per_window": [r["gflops"] for r in runs["MAXENT"]],
                  "matmul_gflops_per_window": [r["matmul_gflops"] for r in runs["MAXENT"]]}))
s2 = runs["SB3_2T"][0]
print(json.dumps({"system": "sb3_2threads", "reference": True, "threads": 2,
                  "windows_updates_per_s": s2["windows_updates_per_s"],
                  "updates_per_s": s2["updates_per_s"]}))
m2 = runs["MAXENT_2T"][0]
print(json.dumps({"system": "maxent_2critic_threads", "reference": True, "threads": 2,
                  "windows_updates_per_s": m2["windows_updates_per_s_2critic_threads"],
                  "updates_per_s": m2["updates_per_s_2critic_threads"]}))
if m2.get("updates_per_s_overlap") is not None:
    print(json.dumps({"system": "maxent_overlap", "reference": True, "threads": 2,
                      "windows_updates_per_s": m2["windows_updates_per_s_overlap"],
                      "updates_per_s": m2["updates_per_s_overlap"]}))
sb3_med, mx_med = statistics.median(sb3), statistics.median(mx)
summary = {"hidden": first["hidden"], "sb3_updates_per_s": sb3_med,
           "maxent_updates_per_s": mx_med, "ratio": mx_med / sb3_med}
train = runs["TRAIN"][0]
if train:
    print(json.dumps({"system": "maxent_train", "steps": train["steps"],
                      "updates": train["updates"], "updates_per_s": train["updates_per_s"],
                      "wall_s": train["wall_s"]}))
    best = max(sb3_med, s2["updates_per_s"])
    summary.update(train_updates_per_s=train["updates_per_s"], sb3_best_updates_per_s=best,
                   train_vs_sb3_best=train["updates_per_s"] / best)
print(json.dumps(summary))
'
