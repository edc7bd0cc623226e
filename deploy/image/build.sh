#!/usr/bin/env bash
# Build the image (tag $SEXTANT_IMAGE, default sextant:0.1.0) with podman or docker, on the base
# base.sh picks. Exit 77 when this machine cannot build images at all (see common.sh).
set -euo pipefail
# shellcheck source=deploy/image/common.sh
source "$(dirname "$0")/common.sh"
select_engine

read -r BUILD_BASE RUNTIME_BASE < <("$IMAGE_DIR/base.sh" || echo "FAILED $?")
if [ "$BUILD_BASE" = FAILED ]; then
    [ "$RUNTIME_BASE" = "$SKIP" ] && exit "$SKIP"
    log "no base image"
    exit 1
fi

# A host that trusts a TLS-inspecting proxy's CA hands that bundle to the build as a secret.
CA="${SEXTANT_BUILD_CA:-${PIP_CERT:-${SSL_CERT_FILE:-}}}"
# The build's pip needs the package index: ask it from here first, --isolated from this host's
# own pip settings (local mirrors, wheel folders), as the build is.
if python3 -m pip --version >/dev/null 2>&1; then
    probe=(python3 -m pip --isolated --disable-pip-version-check index versions pip)
    [ -f "$CA" ] && probe+=(--cert "$CA")
    "${probe[@]}" >/dev/null 2>&1 || skip "the package index cannot be reached from here"
fi

args=(--tag "$IMAGE" --build-arg "PYTHON_IMAGE=$BUILD_BASE" --build-arg "RUNTIME_IMAGE=$RUNTIME_BASE")
[ -f "$CA" ] && args+=(--secret "id=build-ca,src=$CA")
# podman: docker's image format keeps the HEALTHCHECK (OCI has no field for it), and no
# intermediate images are kept (each would hold a copy of the build stage's venv)
[ "$ENGINE" = podman ] && args+=(--format docker --layers=false)

previous="$("$ENGINE" image inspect --format '{{.Id}}' "$IMAGE" 2>/dev/null || true)"
started="$(now)"
log "$ENGINE build on $BUILD_BASE (runtime $RUNTIME_BASE)"
"$ENGINE" build "${args[@]}" "$REPO_ROOT" >&2
log "built $IMAGE in $(seconds_since "$started") s: $(image_size_mb "$IMAGE") MB"
# the image this one replaced, now untagged (kept if a container still uses it)
if [ -n "$previous" ] && [ "$previous" != "$("$ENGINE" image inspect --format '{{.Id}}' "$IMAGE")" ]; then
    "$ENGINE" rmi "$previous" >/dev/null 2>&1 || true
fi
