#!/usr/bin/env bash
# Creates clients/python/.venv with the pinned requirements.txt (grpcio, protobuf, numpy,
# gymnasium, grpcio-health-checking, grpcio-reflection, mujoco: everything the tests and the env
# host need, MuJoCo environments included; the mujoco wheel brings its own library) and checks
# that they import. Idempotent and quick when the venv is already right: it reinstalls only when
# requirements.txt changed since the last successful install (a copy is kept as
# .venv/.installed-requirements) or something no longer imports. Uses $PYTHON (default python3,
# which must be CPython >= 3.11 for these pins) to create the venv.
# Afterwards: export MAXENT_PYTHON="$PWD/clients/python/.venv/bin/python"
set -euo pipefail
cd "$(dirname "$0")"
BASE="${PYTHON:-python3}"
STAMP=.venv/.installed-requirements
check() {
  .venv/bin/python -c 'import grpc, grpc_health.v1.health, grpc_reflection.v1alpha.reflection, gymnasium, mujoco, numpy, google.protobuf; import maxent_client, maxent_client.env_host' 2>/dev/null
}
if [ -x .venv/bin/python ] && cmp -s requirements.txt "$STAMP" && check; then
  echo "[setup-venv] $(pwd)/.venv is ready" >&2
  exit 0
fi
[ -x .venv/bin/python ] || "$BASE" -m venv .venv
.venv/bin/python -m pip install --quiet --disable-pip-version-check -r requirements.txt
check || { echo "[setup-venv] the venv does not import grpc/grpc_health/grpc_reflection/gymnasium/mujoco/numpy/maxent_client" >&2; exit 1; }
cp requirements.txt "$STAMP"
echo "[setup-venv] $(pwd)/.venv is ready" >&2
