#!/usr/bin/env bash
# Checks the ordinary multi-stage deploy/Dockerfile on a machine that cannot pull images: it
# makes local stand-ins for its two base images (`debian:bookworm-slim` from a debootstrap
# minbase; `rust:1.95-bookworm` from a minbase with gcc and libc6-dev plus this host's Rust
# toolchain in /usr/local), then runs the Dockerfile unchanged (a cold release build inside,
# ~15 minutes on 2 cores, crates fetched from the registry) and smoke-tests the image it built:
# --version, and `maxent replay` answering `maxent health` inside the container.
#
#   sudo deploy/check-dockerfile.sh            # needs root for debootstrap; MIRROR=<Debian mirror URL>
#
# Base images already present under those names are used as they are (on a machine with a
# registry, the real ones). Nothing is pushed anywhere; the stand-ins stay in the local engine.
set -euo pipefail
cd "$(dirname "$0")/.."
tag=maxent:dockerfile-check
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
mirror="${MIRROR:-$(grep -m1 '^URIs:' /etc/apt/sources.list.d/debian.sources 2>/dev/null | awk '{print $2}')}"

have() { docker image inspect "$1" >/dev/null 2>&1; }
if ! have debian:bookworm-slim; then
  echo "[check-dockerfile] making debian:bookworm-slim with debootstrap" >&2
  debootstrap --variant=minbase --include=ca-certificates bookworm "$work/slim" "$mirror" >&2
  tar -C "$work/slim" -c . | docker import - debian:bookworm-slim >&2
fi
if ! have rust:1.95-bookworm; then
  echo "[check-dockerfile] making rust:1.95-bookworm with debootstrap and this host's toolchain" >&2
  debootstrap --variant=minbase --include=ca-certificates,gcc,libc6-dev bookworm "$work/rust" "$mirror" >&2
  toolchain=$(rustc --print sysroot)
  cp -a "$toolchain/." "$work/rust/usr/local/"
  # This host's CA bundle, so the build reaches the registry through the same egress as the
  # host does (some networks re-sign TLS with their own CA).
  cp -L "${SSL_CERT_FILE:-/etc/ssl/certs/ca-certificates.crt}" "$work/rust/etc/ssl/certs/ca-certificates.crt"
  tar -C "$work/rust" -c . | docker import \
    --change 'ENV PATH=/usr/local/cargo/bin:/usr/local/bin:/usr/bin:/bin' \
    --change 'ENV CARGO_HOME=/usr/local/cargo' - rust:1.95-bookworm >&2
fi
echo "[check-dockerfile] docker build -f deploy/Dockerfile ." >&2
docker build -f deploy/Dockerfile -t "$tag" . >&2
docker run --rm "$tag" --version
name="maxent-dockerfile-check-$$"
docker run -d --rm --name "$name" "$tag" replay --data-dir /data/replay >/dev/null
ok=0
for _ in $(seq 1 40); do
  if docker exec "$name" /usr/local/bin/maxent health --addr http://127.0.0.1:50051 >/dev/null 2>&1; then ok=1; break; fi
  sleep 0.5
done
docker rm -f "$name" >/dev/null
docker rmi "$tag" >/dev/null
[ "$ok" = 1 ] || { echo "[check-dockerfile] FAIL: replay in the image did not report SERVING" >&2; exit 1; }
echo "[check-dockerfile] OK: deploy/Dockerfile builds and its image serves" >&2
