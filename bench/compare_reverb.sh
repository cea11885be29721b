#!/usr/bin/env bash
# Compare replay throughput: Reverb (dm-reverb, through its Python client as Acme uses it)
# against `maxent bench replay`, side by side in one invocation.
#
# Both move Pendulum-sized transitions (obs 3 float32, action 1, reward, discount, next obs 3)
# over loopback. The two alternate, ROUNDS times: a bench/reverb_bench.py run (inserts with 1
# and 4 writer threads, one item per transition with at most 5 in flight; then the table is
# topped up to 1M items and sampled in batches of 256 through Acme's tf.data path and through
# client.sample), then `maxent bench replay --json --seconds 3` (its shm and gRPC transports,
# inserts in batches of 1024, samples of 256 from a 1M table; see `maxent bench replay --help`).
# Each run is a fresh process with its own server, so both see the same machine state.
#
# Run from the repository root:
#   bash bench/compare_reverb.sh             # > results.jsonl to keep the JSON lines
# Knobs (environment): ROUNDS (2), BENCH_SECONDS (3 per measurement, both systems),
#   REVERB_TABLE_SIZE (1000000), MAXENT (path of the maxent binary).
#
# stdout: every JSON line of every run with "round" added (Reverb lines have "system":
# "reverb", maxent's get "system": "maxent"), then one ratio line per comparison:
# {"ratio": "maxent/reverb", "op": "insert"|"sample", "writers": N, "maxent_transport": ..,
#  "maxent_transitions_per_s": mean over rounds, "reverb_transitions_per_s": mean, "value": ..}
# for insert with 1 and 4 writers and for sample (Reverb's tf_dataset line), against each of
# maxent's transports. Progress and both servers' logs go to stderr.
#
# First run: creates bench/.venv/reverb-venv (python3 -m venv; under the git-ignored
# bench/.venv) and pip-installs dm-reverb 0.14.0 with tensorflow-cpu 2.15.1 (the TensorFlow
# line that dm-reverb 0.14.0 is built against; a few hundred MB to download). If the install or
# `import reverb` fails, the error is printed as {"system": "reverb", "error": ..} and only
# maxent is measured. target/release/maxent is built with cargo if it is missing.
set -euo pipefail

cd "$(dirname "$0")/.."
ROUNDS="${ROUNDS:-2}"
BENCH_SECONDS="${BENCH_SECONDS:-3}"
REVERB_TABLE_SIZE="${REVERB_TABLE_SIZE:-1000000}"
MAXENT="${MAXENT:-target/release/maxent}"
VENV=bench/.venv/reverb-venv
REVERB_PKGS=(dm-reverb==0.14.0 tensorflow-cpu==2.15.1)

log() { echo "[compare_reverb] $*" >&2; }
OUTDIR=$(mktemp -d)
trap 'rm -rf "$OUTDIR"' EXIT

# --- 1. Reverb's environment (REVERB_ERR is set when it cannot be used) ----------------------
REVERB_ERR=""
PY="$VENV/bin/python"
if [ ! -x "$PY" ] || ! "$PY" -c 'import reverb' >/dev/null 2>&1; then
  log "installing ${REVERB_PKGS[*]} into $VENV"
  if ! { [ -x "$PY" ] || python3 -m venv "$VENV"; } >"$OUTDIR/install.log" 2>&1 \
     || ! "$VENV/bin/pip" install --disable-pip-version-check "${REVERB_PKGS[@]}" \
          >>"$OUTDIR/install.log" 2>&1; then
    REVERB_ERR="pip install failed: $(tail -n 5 "$OUTDIR/install.log" | tr '\n' ' ')"
  elif ! "$PY" -c 'import reverb' >"$OUTDIR/import.log" 2>&1; then
    REVERB_ERR="import reverb failed: $(tail -n 5 "$OUTDIR/import.log" | tr '\n' ' ')"
  fi
fi
if [ -n "$REVERB_ERR" ]; then
  log "Reverb is not available; measuring maxent only"
  python3 -c 'import json,sys; print(json.dumps({"system": "reverb", "error": sys.argv[1]}))' \
    "$REVERB_ERR"
fi

# --- 2. The maxent binary --------------------------------------------------------------------
if [ ! -x "$MAXENT" ]; then
  log "building $MAXENT"
  cargo build --release -p maxent-cli >&2
fi

# --- 3. Alternating runs ---------------------------------------------------------------------
# Each run's JSON lines are tagged with the system and round and appended to $OUTDIR/all.jsonl.
tag() {
  python3 -c '
import json, sys
system, rnd = sys.argv[1], int(sys.argv[2])
for line in sys.stdin:
    line = line.strip()
    if line.startswith("{"):
        row = json.loads(line)
        row.setdefault("system", system)
        row["round"] = rnd
        print(json.dumps(row))
' "$1" "$2"
}

for r in $(seq 1 "$ROUNDS"); do
  if [ -z "$REVERB_ERR" ]; then
    log "round $r/$ROUNDS: reverb"
    TF_CPP_MIN_LOG_LEVEL=2 "$PY" bench/reverb_bench.py --seconds "$BENCH_SECONDS" \
      --writers 1,4 --table-size "$REVERB_TABLE_SIZE" | tag reverb "$r" | tee -a "$OUTDIR/all.jsonl"
  fi
  log "round $r/$ROUNDS: maxent"
  "$MAXENT" bench replay --json --seconds "$BENCH_SECONDS" | tag maxent "$r" \
    | tee -a "$OUTDIR/all.jsonl"
done

# --- 4. Ratios -------------------------------------------------------------------------------
python3 - "$OUTDIR/all.jsonl" <<'EOF'
import json, statistics, sys

rows = [json.loads(l) for l in open(sys.argv[1])]

def mean_rate(system, op, writers, **match):
    got = [r["transitions_per_s"] for r in rows
           if r.get("system") == system and r.get("op") == op and r.get("writers") == writers
           and all(r.get(k) == v for k, v in match.items())]
    return (statistics.mean(got), len(got)) if got else (None, 0)

for op, writers, reverb_match in [("insert", 1, {}), ("insert", 4, {}),
                                  ("sample", 1, {"path": "tf_dataset"})]:
    rv, n_rv = mean_rate("reverb", op, writers, **reverb_match)
    for transport in ("shm", "grpc"):
        mx, n_mx = mean_rate("maxent", op, writers, transport=transport)
        print(json.dumps({
            "ratio": "maxent/reverb", "op": op, "writers": writers,
            "maxent_transport": transport,
            "maxent_transitions_per_s": mx, "reverb_transitions_per_s": rv,
            "runs": {"maxent": n_mx, "reverb": n_rv},
            "value": (mx / rv) if (mx is not None and rv) else None,
        }))
EOF
