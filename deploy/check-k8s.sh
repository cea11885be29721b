#!/usr/bin/env bash
# Validates the Kubernetes manifests in deploy/k8s against the Kubernetes API schemas (strict:
# unknown fields are errors) with the `kubernetes-validate` package from PyPI, installed into
# deploy/.venv-k8s on first use, then deploy/check_k8s_restricted.py (the "restricted" Pod
# Security Standard and the project's rules). Exits non-zero if any resource fails.
set -euo pipefail
cd "$(dirname "$0")/.."
venv=deploy/.venv-k8s
if [ ! -x "$venv/bin/kubernetes-validate" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q "kubernetes-validate==1.37.0"
fi
base=(deploy/k8s/secret.yaml deploy/k8s/networkpolicy.yaml deploy/k8s/replay.yaml deploy/k8s/learner.yaml deploy/k8s/actor.yaml)
"$venv/bin/kubernetes-validate" --strict "${base[@]}"
# The "restricted" Pod Security Standard, limits, probes, image tags, the replay NetworkPolicy.
"$venv/bin/python" deploy/check_k8s_restricted.py "${base[@]}"
# The Gymnasium overlay (env-host sidecars), rendered by kustomize where kubectl has it.
if command -v kubectl >/dev/null 2>&1; then
  rendered="$(mktemp --suffix=.yaml)"
  trap 'rm -f "$rendered"' EXIT
  kubectl kustomize deploy/k8s-gym > "$rendered"
  "$venv/bin/kubernetes-validate" --strict "$rendered"
  "$venv/bin/python" deploy/check_k8s_restricted.py "$rendered"
fi
