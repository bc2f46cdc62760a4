#!/usr/bin/env bash
# Build the Docker image from a clean clone and run the demo and the tests inside it,
# without a Docker engine: a Debian base from mmdebstrap, imported with podman, the
# image built and run with buildah (chroot isolation: no cgroups or rlimits needed).
# Then the containerised demo's table must equal the one printed outside.
#
#   bash docker/check.sh            (or: make docker-check)
#
# Needs (Debian packages): mmdebstrap buildah podman; run as root.  Local facts of the
# machine it runs on stay here, not in the Dockerfile: the host's CA certificates are
# mounted read-only into every build and run step (pip behind a TLS-inspecting proxy).
# Takes about 20 minutes on a 2-core machine; writes its log under docker/check-output/.
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$(pwd)
SUITE=${SUITE:-trixie}                  # Debian release of the base (Python 3.13)
IMAGE=${IMAGE:-localhost/fenicsfiber:check}
BASE_IMAGE=localhost/fenicsfiber-base:$SUITE
OUT=$REPO/docker/check-output
WORK=$(mktemp -d /tmp/fenicsfiber-docker.XXXXXX)
trap 'rm -rf "$WORK"' EXIT
mkdir -p "$OUT"
CERTS=(-v /etc/ssl/certs:/etc/ssl/certs:ro)

for tool in mmdebstrap buildah podman; do
  command -v "$tool" >/dev/null || { echo "docker-check: $tool not found (apt-get install mmdebstrap buildah podman)" >&2; exit 2; }
done

step() { echo "docker-check: $* ($(date +%T))"; }

# 1. the base: a minimal Debian with what the Dockerfile's BASE must have
if ! podman image exists "$BASE_IMAGE"; then
  step "building the $SUITE base with mmdebstrap"
  mmdebstrap --variant=apt --include=ca-certificates,python3,python3-venv,make \
    "$SUITE" "$WORK/base.tar" >"$OUT/mmdebstrap.log" 2>&1
  podman import "$WORK/base.tar" "$BASE_IMAGE" >/dev/null
fi

# 2. a clean clone of what is committed: nothing from this work tree's .venv or results
step "cloning $(git rev-parse --short HEAD)"
git clone -q "$REPO" "$WORK/src"

# 3. the image, from the clean clone
step "building $IMAGE"
buildah bud --isolation chroot --layers=false "${CERTS[@]}" \
  --build-arg BASE="$BASE_IMAGE" -f docker/Dockerfile -t "$IMAGE" "$WORK/src" \
  >"$OUT/build.log" 2>&1 || { tail -30 "$OUT/build.log" >&2; exit 1; }

# 4. the demo and the tests inside the image
container=$(buildah from "$IMAGE")
trap 'buildah rm "$container" >/dev/null 2>&1 || true; rm -rf "$WORK"' EXIT
inside() { buildah run --isolation chroot "${CERTS[@]}" "$container" -- "$@"; }

step "make demo inside"
inside make demo >"$OUT/demo-inside.txt" 2>&1 || { tail -30 "$OUT/demo-inside.txt" >&2; exit 1; }
step "make test inside"
inside make test >"$OUT/test-inside.txt" 2>&1 || { tail -30 "$OUT/test-inside.txt" >&2; exit 1; }
tail -3 "$OUT/test-inside.txt"

# 5. the same demo outside, on the same commit, compared line by line (the table only)
step "make demo outside"
(cd "$WORK/src" && make demo) >"$OUT/demo-outside.txt" 2>&1
# the comparison table's rows (a scene name, then a number) with the wall-time column (the
# second last of the 19) blanked, and the u_inf/h_crit fit's row
table() { awk '$2 ~ /^[0-9][0-9.e+-]*$/ { if (NF >= 19) $(NF-1) = "-"; print }' "$1"; }
if diff <(table "$OUT/demo-outside.txt") <(table "$OUT/demo-inside.txt") >"$OUT/demo.diff"; then
  step "demo table inside = outside ($(table "$OUT/demo-inside.txt" | wc -l) lines)"
  table "$OUT/demo-inside.txt"
else
  echo "docker-check: the demo table differs inside the image:" >&2
  cat "$OUT/demo.diff" >&2
  exit 1
fi
step "passed"
