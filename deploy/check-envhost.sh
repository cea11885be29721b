#!/usr/bin/env bash
# Checks the env-host image (deploy/Dockerfile.envhost, unchanged) and docker-compose's `gym`
# profile on a machine that cannot pull images. It makes a local stand-in for the Dockerfile's
# base image, `python:3.11-slim`, from a debootstrap minbase with Debian's Python 3.11 and pip
# (at /usr/local/bin/python and pip, as in the real image), builds the env-host image (pip
# fetches the package's mujoco extra from the package index inside the build), and then:
#
# 1. runs it and steps HalfCheetah-v5 through it from this host (`maxent env step --env
#    grpc://127.0.0.1:PORT/HalfCheetah-v5`): the numbers equal a host started here, outside any
#    container, line for line;
# 2. brings up the compose `gym` profile (replay, learner, 2 actors, the env host) on a
#    Pendulum-v1 served by the env host and checks that the actors' transitions reach replay
#    and the learner updates, then takes it down.
#
#   sudo deploy/check-envhost.sh      # needs root for debootstrap; MIRROR=<Debian mirror URL>
#
# A base image already present under that name is used as it is (on a machine with a
# registry, the real one). The maxent image comes from deploy/build-image.sh (this host's
# binary; MAXENT=path to skip cargo). Nothing is pushed anywhere.
set -euo pipefail
cd "$(dirname "$0")/.."
work=$(mktemp -d)
project=maxent-envhost-check
cleanup() {
  docker rm -f "$project-host" >/dev/null 2>&1 || true
  docker-compose -p "$project" -f deploy/docker-compose.yml --profile gym down -v >/dev/null 2>&1 || true
  [ -n "${local_host:-}" ] && kill "$local_host" 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT
mirror="${MIRROR:-$(grep -m1 '^URIs:' /etc/apt/sources.list.d/debian.sources 2>/dev/null | awk '{print $2}')}"
bin="${MAXENT:-target/release/maxent}"
log() { echo "[check-envhost] $*" >&2; }

have() { docker image inspect "$1" >/dev/null 2>&1; }
if ! have python:3.11-slim; then
  log "making python:3.11-slim with debootstrap (Debian bookworm's Python 3.11)"
  debootstrap --variant=minbase --include=ca-certificates,passwd,python3,python3-pip bookworm "$work/py" "$mirror" >&2
  # As in the real image: python and pip on PATH in /usr/local/bin, pip free to install.
  ln -s /usr/bin/python3 "$work/py/usr/local/bin/python"
  ln -s /usr/bin/pip3 "$work/py/usr/local/bin/pip"
  rm -f "$work"/py/usr/lib/python3*/EXTERNALLY-MANAGED
  # This host's CA bundle, so pip reaches the index through the same egress as the host does.
  cp -L "${SSL_CERT_FILE:-/etc/ssl/certs/ca-certificates.crt}" "$work/py/etc/ssl/certs/ca-certificates.crt"
  tar -C "$work/py" -c . | docker import \
    --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV PIP_CERT=/etc/ssl/certs/ca-certificates.crt' - python:3.11-slim >&2
fi
log "docker build -f deploy/Dockerfile.envhost ."
docker build -f deploy/Dockerfile.envhost -t maxent-envhost:latest . >&2

[ -x "$bin" ] || cargo build --release -p maxent-cli >&2
export MAXENT_PYTHON="${MAXENT_PYTHON:-$PWD/clients/python/.venv/bin/python}"
[ -x "$MAXENT_PYTHON" ] || bash clients/python/setup-venv.sh >&2

free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])'; }

# 1. The image alone, published on a loopback port, against a host outside any container.
port=$(free_port)
# The image listens on 0.0.0.0 inside its container, which it refuses to do without a token.
host_token=$(python3 -c 'import secrets; print(secrets.token_hex(32))')
docker run -d --name "$project-host" -p "127.0.0.1:$port:50061" -e MAXENT_AUTH_TOKEN="$host_token" \
  maxent-envhost:latest >/dev/null
PYTHONPATH=clients/python "$MAXENT_PYTHON" -m maxent_client.env_host --listen 127.0.0.1:0 \
  --log-level WARNING > "$work/local.ready" 2>/dev/null &
local_host=$!
for _ in $(seq 1 120); do
  "$bin" health --addr "http://127.0.0.1:$port" >/dev/null 2>&1 && [ -s "$work/local.ready" ] && break
  sleep 1
done
"$bin" health --addr "http://127.0.0.1:$port" >&2
local_addr=$(python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))["listening"])' "$work/local.ready")
python3 -c 'import random; r=random.Random(0); print("\n".join(str([round(r.uniform(-1,1),3) for _ in range(6)]) for _ in range(1100)))' > "$work/actions"
MAXENT_AUTH_TOKEN="$host_token" "$bin" env step --env "grpc://127.0.0.1:$port/HalfCheetah-v5" --seed 3 \
  < "$work/actions" > "$work/container.jsonl"
"$bin" env step --env "grpc://$local_addr/HalfCheetah-v5" --seed 3 < "$work/actions" > "$work/local.jsonl"
lines=$(wc -l < "$work/container.jsonl")
[ "$lines" -eq 1102 ] || { log "FAIL: $lines lines from the container, 1102 expected (reset, 1000 steps, truncation, reset, 99)"; exit 1; }
cmp -s "$work/container.jsonl" "$work/local.jsonl" || { log "FAIL: the container's HalfCheetah-v5 differs from the local host's"; exit 1; }
log "ok: 1100 HalfCheetah-v5 steps through the container equal a local host's, line for line"
docker rm -f "$project-host" >/dev/null

# 2. The compose gym profile, on Pendulum-v1 from the env host.
MAXENT="$bin" deploy/build-image.sh maxent:latest >&2
replay_port=$(free_port)
learner_port=$(free_port)
export MAXENT_ENV=grpc://envhost:50061/Pendulum-v1 MAXENT_UPDATES=100000
export MAXENT_REPLAY_PORT=$replay_port MAXENT_POLICY_PORT=$learner_port
docker-compose -p "$project" -f deploy/docker-compose.yml --profile gym up -d --scale actor=2 >&2
ok=
for _ in $(seq 1 180); do
  s=$("$bin" status --replay "http://127.0.0.1:$replay_port" --learner "http://127.0.0.1:$learner_port" --json 2>/dev/null || true)
  if python3 - "$s" <<'PYEOF'
import json, sys
try:
    s = json.loads(sys.argv[1])
except ValueError:
    sys.exit(1)
tables = ((s.get("replay") or {}).get("info") or {}).get("tables") or []
size = max((t.get("size", 0) for t in tables), default=0)
updates = ((s.get("learner") or {}).get("info") or {}).get("updates", 0)
print(f"[check-envhost] replay holds {size}, learner at {updates} updates", file=sys.stderr)
sys.exit(0 if size >= 3000 and updates >= 500 else 1)
PYEOF
  then ok=1; break; fi
  sleep 2
done
[ -n "$ok" ] || { docker-compose -p "$project" -f deploy/docker-compose.yml logs --tail 30 >&2; log "FAIL: the gym profile did not fill replay and train"; exit 1; }
log "ok: the compose gym profile trains on envs from the env-host container"
