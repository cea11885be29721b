#!/usr/bin/env bash
# Validates the Kubernetes manifests in deploy/k8s against the Kubernetes API schemas (strict:
# unknown fields are errors) with the `kubernetes-validate` package from PyPI, installed into
# deploy/.venv-k8s on first use. Exits non-zero if any resource fails.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=deploy/.venv-k8s
if [ ! -x "$venv/bin/kubernetes-validate" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q "kubernetes-validate==1.37.0"
fi
"$venv/bin/kubernetes-validate" --strict deploy/k8s/replay.yaml deploy/k8s/learner.yaml deploy/k8s/actor.yaml
