#!/usr/bin/env bash
# Builds the maxent runtime image without a registry: `FROM scratch` with the host's release
# binary and exactly the shared libraries it links (found with ldd), a passwd entry for the
# non-root user, /data and /tmp. The result behaves as the image deploy/Dockerfile builds on a
# machine that can pull its base images (same entrypoint, user, working dir and env).
#
#   deploy/build-image.sh [TAG]      # default tag maxent:latest; MAXENT=path/to/binary to skip cargo
set -euo pipefail
cd "$(dirname "$0")/.."
tag="${1:-maxent:latest}"
bin="${MAXENT:-target/release/maxent}"
if [ -z "${MAXENT:-}" ]; then
  cargo build --release -p maxent-cli >&2
fi
[ -x "$bin" ] || { echo "no binary at $bin" >&2; exit 1; }

ctx=$(mktemp -d)
trap 'rm -rf "$ctx"' EXIT
root="$ctx/rootfs"
mkdir -p "$root/usr/local/bin" "$root/etc" "$root/data" "$root/tmp"
cp "$bin" "$root/usr/local/bin/maxent"
# The dynamic loader and every library the binary needs, at the same paths as on the host.
for lib in $(ldd "$bin" | grep -o '/[^ ]*' | sort -u); do
  mkdir -p "$root$(dirname "$lib")"
  cp -L "$lib" "$root$lib"
done
echo "root:x:0:0:root:/root:/sbin/nologin" > "$root/etc/passwd"
echo "maxent:x:10001:10001:maxent:/data:/sbin/nologin" >> "$root/etc/passwd"
printf 'root:x:0:\nmaxent:x:10001:\n' > "$root/etc/group"
echo maxent > "$root/etc/hostname"
chmod 1777 "$root/tmp"
cat > "$ctx/Dockerfile" <<'DOCKERFILE'
FROM scratch
COPY --chown=10001:10001 rootfs/ /
USER maxent
WORKDIR /data
ENV RUST_LOG=info
ENTRYPOINT ["/usr/local/bin/maxent"]
CMD ["--help"]
DOCKERFILE
docker build -q -t "$tag" "$ctx" >&2
docker run --rm "$tag" --version
echo "built $tag" >&2
