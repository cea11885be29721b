#!/usr/bin/env bash
# The README's test command: everything, on a fresh machine, with nothing passing by skipping.
# Sets up the Python venv the tests need (clients/python/setup-venv.sh: grpcio, gymnasium, the
# MuJoCo wheel), requires it, requires Docker where an engine answers, checks the Kubernetes
# manifests (deploy/check-k8s.sh), then runs
# `cargo test --release --workspace`, which includes the Python package's own unittest suite
# (tests/python_client.rs::python_unit_tests) and the tests against real Python processes, then
# the Python clients' exit stress (scripts/exit_stress.py) and the chaos soak's CI version
# (scripts/soak.py).
set -euo pipefail
cd "$(dirname "$0")/.."
bash clients/python/setup-venv.sh
export MAXENT_PYTHON="$PWD/clients/python/.venv/bin/python" MAXENT_REQUIRE_PYTHON=1
if docker info >/dev/null 2>&1 && command -v docker-compose >/dev/null 2>&1; then
  export MAXENT_REQUIRE_DOCKER=1
else
  echo "[test] no usable Docker engine here: the compose tests report themselves skipped" >&2
fi
# The Kubernetes manifests: API schemas and the "restricted" Pod Security Standard (seconds).
bash deploy/check-k8s.sh >/dev/null
cargo test --release --workspace "$@"
# Exits of the Python example clients (rollouts and actors over TCP and Unix sockets, the env
# host under SIGTERM), 60 runs four at a time beside a busy loop (about 30 s): any hang or exit
# more than a second after a run's last output fails. The long version: --runs 500 (bench/README).
clients/python/.venv/bin/python scripts/exit_stress.py --bin target/release/maxent --runs 60 \
  --parallel 4 --load 1 --out target/exit-stress-ci
# The chaos soak at CI length (one to four minutes): a 30000-step `maxent up` run with a random
# process SIGKILLed every 8-15 s (at least 3 kills, or it fails: a run that outpaces its kills
# tests nothing; 14000 steps took only 34 s on a 2-vCPU machine with AVX-512, too short for 3
# kills 8-20 s apart), then exactly-once, memory, disk and learning checks (its report is in
# target/soak-ci/report.md). The 30-minute run: python3 scripts/soak.py (see the README).
python3 scripts/soak.py --bin target/release/maxent --duration 180 --steps 30000 \
  --kill-min 8 --kill-max 15 --min-kills 3 --min-return -300 --out target/soak-ci
