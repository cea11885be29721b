#!/usr/bin/env bash
# Check maxent's built-in envs step by step against Gymnasium's (see bench/check_envs.py).
# Run from anywhere:  bash bench/check_envs.sh [--verbose] [--seeds N]
# Sets up bench/.venv on first use (bench/venv.sh) and builds target/release/maxent if missing.
# Exits non-zero on any mismatch.
set -euo pipefail
cd "$(dirname "$0")/.."
source bench/venv.sh
MAXENT="${MAXENT:-target/release/maxent}"
if [ ! -x "$MAXENT" ]; then
  echo "[bench] building $MAXENT" >&2
  cargo build --release -p maxent-cli >&2
fi
exec "$PY" bench/check_envs.py --maxent "$MAXENT" "$@"
