#!/usr/bin/env bash
# Creates clients/python/.venv with the pinned requirements (grpcio, protobuf, numpy, gymnasium,
# grpcio-tools) and checks that the package imports. Safe to re-run: an existing venv that
# already imports everything is kept. Uses $PYTHON (default python3) to create the venv.
# Afterwards: export MAXENT_PYTHON="$PWD/clients/python/.venv/bin/python"
set -euo pipefail
cd "$(dirname "$0")"
BASE="${PYTHON:-python3}"
check() {
  .venv/bin/python -c 'import grpc, gymnasium, numpy, google.protobuf; import maxent_client' 2>/dev/null
}
if [ -x .venv/bin/python ] && check; then
  echo "[setup-venv] $(pwd)/.venv is ready" >&2
  exit 0
fi
"$BASE" -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r requirements.txt
check || { echo "[setup-venv] the venv does not import grpc/gymnasium/numpy/maxent_client" >&2; exit 1; }
echo "[setup-venv] $(pwd)/.venv is ready" >&2
