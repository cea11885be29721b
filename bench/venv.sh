# Sourced by bench/compare_sb3.sh and bench/check_envs.sh (not run on its own): makes sure
# bench/.venv exists and holds bench/requirements-sb3.txt, then sets PY to its python.
#
# The venv is created with `python3 -m venv` when missing. The pinned set is installed with
# `pip install --no-deps -r` (see requirements-sb3.txt for why) and reinstalled only when that
# file changes: a copy of it is kept as bench/.venv/.installed-requirements after a successful
# install, so an interrupted install is simply retried on the next run.

VENV=bench/.venv
REQ=bench/requirements-sb3.txt
STAMP="$VENV/.installed-requirements"

if [ ! -x "$VENV/bin/python" ]; then
  echo "[bench] creating $VENV" >&2
  python3 -m venv "$VENV"
fi
if ! cmp -s "$REQ" "$STAMP"; then
  echo "[bench] installing $REQ into $VENV (the first time downloads ~2.5 GB)" >&2
  "$VENV/bin/pip" install --disable-pip-version-check --no-deps -r "$REQ" >&2
  cp "$REQ" "$STAMP"
fi
PY="$VENV/bin/python"
if ! "$PY" -c 'import torch, stable_baselines3, gymnasium' 2>/dev/null; then
  echo "[bench] $VENV does not import torch, stable_baselines3 and gymnasium;" \
    "delete it and rerun" >&2
  exit 1
fi
