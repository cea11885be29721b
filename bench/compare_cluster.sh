#!/usr/bin/env bash
# Wall-clock time to reach a return threshold (-200) on Pendulum-v1: `maxent up` (the cluster:
# replay, learner and ACTORS actor processes on shared memory) against `maxent train` (one
# process) and against Stable-Baselines3's SAC, one after the other in the same run.
#
#   1. `maxent bench cluster --json`: collection env steps/s with 1, 2, 4, 8 actors and the
#      weight-broadcast latency (its JSON lines go to stdout as they are; skipped when the
#      binary has no such subcommand).
#   2. `maxent up --env Pendulum-v1 --actors ACTORS --steps STEPS --seed SEED
#      --eval-every EVAL_EVERY --json`. Time to threshold = unix_s of the learner's first
#      evaluation with eval_return_mean >= THRESHOLD minus the unix time just before `up` was
#      launched, so the cluster's start-up counts.
#   3. `maxent train --env Pendulum-v1 --steps STEPS --seed SEED --eval-every EVAL_EVERY --json`.
#      Time to threshold = the first crossing evaluation's unix_s minus the launch time when the
#      record has unix_s, else its wall_s (counted from the start of training, a few ms after
#      the process starts).
#   4. SB3 SAC (bench/sb3_time_to_threshold.py, versions pinned in requirements-sb3.txt,
#      torch.set_num_threads(1)) with maxent's Pendulum-v1 preset, i.e. rl-baselines3-zoo's
#      Pendulum-v1 SAC settings: learning_rate 1e-3 and every other value SB3's default, which
#      are maxent's defaults too (buffer 1M, learning_starts 100, batch 256, gamma 0.99,
#      tau 0.005, train_freq 1, gradient_steps 1, ent_coef auto from 1.0, target entropy -1,
#      256-256 actor and twin critics). It evaluates every EVAL_EVERY env steps on a separate
#      Pendulum-v1. Time to threshold = wall_s of the first crossing, counted from just before
#      model construction; interpreter start-up plus imports are reported apart (sb3_startup_s).
# All three evaluate with 10 deterministic episodes, and the evaluation time is part of each
# system's wall clock.
#
# Run from the repository root, on an otherwise quiet machine:
#   bash bench/compare_cluster.sh            # > results.jsonl to keep the JSON lines
# Knobs (environment): SEED (0), STEPS (20000 env steps per system), ACTORS (4), EVAL_EVERY
#   (1000 env steps), THRESHOLD (-200), MAXENT (target/release/maxent), SKIP_SB3 (1 skips
#   step 4 and the venv), SKIP_BENCH (1 skips step 1), STOP_AT_THRESHOLD (1: SB3 stops at its
#   first crossing to save time; the maxent commands always run all STEPS).
#
# stdout: the `bench cluster` lines, one line per system ({"system": "maxent_up" | "maxent_train"
# | "sb3", "time_to_threshold_s", "threshold_step", "evals": [[step, return, s], ..], ..}), then
# {"threshold", "seed", "up_s", "train_s", "sb3_s", "up_vs_train" (train_s / up_s),
#  "up_vs_sb3" (sb3_s / up_s), "up_steps", "train_steps", "sb3_steps", ..}
# with null where a system never reached the threshold (or was skipped). Progress on stderr.
#
# Run directories go under a mktemp directory that is removed at exit. The first run creates
# bench/.venv (bench/venv.sh, ~2.5 GB download); target/release/maxent is built if missing.
set -euo pipefail

cd "$(dirname "$0")/.."
SEED="${SEED:-0}"
STEPS="${STEPS:-20000}"
ACTORS="${ACTORS:-4}"
EVAL_EVERY="${EVAL_EVERY:-1000}"
THRESHOLD="${THRESHOLD:--200}"
MAXENT="${MAXENT:-target/release/maxent}"
SKIP_SB3="${SKIP_SB3:-0}"
SKIP_BENCH="${SKIP_BENCH:-0}"
STOP_AT_THRESHOLD="${STOP_AT_THRESHOLD:-1}"

log() { echo "[compare_cluster] $*" >&2; }
now() { date +%s.%N; }

TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT

# --- 0. The Python environment (sets PY) and the maxent binary -------------------------------
if [ "$SKIP_SB3" = 1 ]; then
  PY=python3 # only for reading the JSON lines
else
  source bench/venv.sh
fi
if [ ! -x "$MAXENT" ]; then
  log "building $MAXENT"
  cargo build --release -p maxent-cli >&2
fi
FAILED=0

# --- 1. Collection throughput and weight-broadcast latency -----------------------------------
if [ "$SKIP_BENCH" = 1 ]; then
  log "SKIP_BENCH=1: bench cluster skipped"
elif "$MAXENT" bench cluster --help >/dev/null 2>&1; then
  log "maxent bench cluster --json"
  "$MAXENT" bench cluster --json || { log "bench cluster failed"; FAILED=1; }
else
  log "$MAXENT has no 'bench cluster' subcommand; skipped"
fi

# --- 2. maxent up ----------------------------------------------------------------------------
UP_ARGS=(--env Pendulum-v1 --actors "$ACTORS" --steps "$STEPS" --seed "$SEED" --json --out "$TMP/up")
if "$MAXENT" up --help | grep -q -- '--eval-every'; then
  UP_ARGS+=(--eval-every "$EVAL_EVERY")
else
  log "warning: $MAXENT up has no --eval-every; its learner evaluates on its default schedule"
fi
log "maxent up ${UP_ARGS[*]}"
UP_LAUNCH=$(now)
"$MAXENT" up "${UP_ARGS[@]}" >"$TMP/up.out" || { log "maxent up failed"; FAILED=1; }
UP_END=$(now)

# --- 3. maxent train -------------------------------------------------------------------------
TRAIN_ARGS=(--env Pendulum-v1 --steps "$STEPS" --seed "$SEED" --eval-every "$EVAL_EVERY" --json --out "$TMP/train")
log "maxent train ${TRAIN_ARGS[*]}"
TRAIN_LAUNCH=$(now)
"$MAXENT" train "${TRAIN_ARGS[@]}" >"$TMP/train.out" || { log "maxent train failed"; FAILED=1; }
TRAIN_END=$(now)

# --- 4. Stable-Baselines3 --------------------------------------------------------------------
: >"$TMP/sb3.out"
if [ "$SKIP_SB3" = 1 ]; then
  log "SKIP_SB3=1: SB3 skipped"
else
  SB3_ARGS=(--steps "$STEPS" --eval-every "$EVAL_EVERY" --threshold "$THRESHOLD" --seed "$SEED" --threads 1)
  if [ "$STOP_AT_THRESHOLD" = 1 ]; then SB3_ARGS+=(--stop-at-threshold); fi
  log "sb3 ${SB3_ARGS[*]}"
  OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 "$PY" bench/sb3_time_to_threshold.py \
    --launch-unix "$(now)" "${SB3_ARGS[@]}" >"$TMP/sb3.out" || { log "sb3 failed"; FAILED=1; }
fi

# --- 5. Time to threshold --------------------------------------------------------------------
"$PY" - "$TMP" "$THRESHOLD" "$SEED" "$STEPS" "$ACTORS" "$EVAL_EVERY" \
  "$UP_LAUNCH" "$UP_END" "$TRAIN_LAUNCH" "$TRAIN_END" "$SKIP_SB3" <<'EOF'
import json, os, sys

tmp, threshold, seed, steps, actors, eval_every = sys.argv[1:7]
up_launch, up_end, train_launch, train_end = map(float, sys.argv[7:11])
skip_sb3 = sys.argv[11] == "1"
threshold = float(threshold)


def log(msg):
    print(f"[compare_cluster] {msg}", file=sys.stderr)


def lines(path):
    if not os.path.exists(path):
        return []
    out = []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line.startswith("{"):
                try:
                    out.append(json.loads(line))
                except json.JSONDecodeError:
                    pass
    return out


def last_json(path):
    rows = lines(path)
    return rows[-1] if rows else None


def maxent_curve(metrics, launch, name):
    """[(step, return, seconds since launch)] of the eval records and which clock was used."""
    evals = [r for r in lines(metrics) if r.get("kind") == "eval"]
    if not evals:
        log(f"{name}: no eval records")
        return [], "none"
    if any("unix_s" not in r for r in evals):
        log(f"{name}: eval records without unix_s; using wall_s (from its own start)")
        return [(r.get("step"), r["eval_return_mean"], r["wall_s"]) for r in evals], "wall_s"
    return [(r.get("step"), r["eval_return_mean"], r["unix_s"] - launch) for r in evals], "launch"


def crossing(curve):
    for step, ret, s in curve:
        if ret is not None and ret >= threshold:
            return step, s
    return None, None


results = {}
up_curve, up_clock = maxent_curve(os.path.join(tmp, "up", "learner", "metrics.jsonl"), up_launch, "up")
train_curve, train_clock = maxent_curve(os.path.join(tmp, "train", "metrics.jsonl"), train_launch, "train")
for system, curve, clock, total, out in [
    ("maxent_up", up_curve, up_clock, up_end - up_launch, "up.out"),
    ("maxent_train", train_curve, train_clock, train_end - train_launch, "train.out"),
]:
    step, s = crossing(curve)
    results[system] = (s, step)
    print(json.dumps({
        "system": system, "time_to_threshold_s": s, "threshold_step": step,
        "clock": {"launch": "since launch", "wall_s": "wall_s of the process"}.get(clock),
        "process_s": total, "evals": [list(e) for e in curve],
        "summary": last_json(os.path.join(tmp, out)),
    }))
    log(f"{system}: " + (f"{threshold} reached at step {step} after {s:.1f} s" if s is not None
                         else f"never reached {threshold}") + f" (process {total:.1f} s)")

sb3_startup = None
if skip_sb3:
    results["sb3"] = (None, None)
else:
    rows = lines(os.path.join(tmp, "sb3.out"))
    curve = [(r["step"], r["eval_return_mean"], r["wall_s"]) for r in rows if r.get("kind") == "eval"]
    summ = next((r for r in rows if r.get("kind") == "summary"), None)
    step, s = crossing(curve)
    results["sb3"] = (s, step)
    sb3_startup = summ.get("startup_s") if summ else None
    print(json.dumps({
        "system": "sb3", "time_to_threshold_s": s, "threshold_step": step,
        "clock": "since model construction", "startup_s": sb3_startup,
        "import_s": summ.get("import_s") if summ else None,
        "evals": [list(e) for e in curve], "summary": summ,
    }))
    log("sb3: " + (f"{threshold} reached at step {step} after {s:.1f} s" if s is not None
                   else f"never reached {threshold}")
        + (f" (+{sb3_startup:.1f} s interpreter and imports)" if sb3_startup is not None else ""))

up_s, up_steps = results["maxent_up"]
train_s, train_steps = results["maxent_train"]
sb3_s, sb3_steps = results["sb3"]
ratio = lambda other: other / up_s if other is not None and up_s else None
print(json.dumps({
    "threshold": threshold, "seed": int(seed),
    "up_s": up_s, "train_s": train_s, "sb3_s": sb3_s,
    "up_vs_train": ratio(train_s), "up_vs_sb3": ratio(sb3_s),
    "up_steps": up_steps, "train_steps": train_steps, "sb3_steps": sb3_steps,
    "sb3_startup_s": sb3_startup, "steps": int(steps), "actors": int(actors),
    "eval_every": int(eval_every),
}))
EOF
exit "$FAILED"
