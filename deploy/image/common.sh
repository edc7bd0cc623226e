# shellcheck shell=bash disable=SC2034  # the names are for the scripts that source this file
# Shared by base.sh, build.sh and test.sh: the container engine, the image names, and the
# difference between "this machine cannot build images" (exit 77, a skip) and a failure.

IMAGE_DIR="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
REPO_ROOT="$(cd "$IMAGE_DIR/../.." && pwd)"
IMAGE="${SEXTANT_IMAGE:-sextant:0.1.0}"
# the official base; deploy/image/base.sh falls back to one built from Debian packages
OFFICIAL_BASE="python:3.11-slim" # a short name: docker, and podman's shortnames.conf
LOCAL_BASE="localhost/sextant-python:3.11-bookworm"
LOCAL_RUNTIME_BASE="localhost/sextant-python-runtime:3.11-bookworm"
SKIP=77

log() { printf '[image] %s\n' "$*" >&2; }

# An obstacle outside the project (no engine, no mirror, no index): say why, exit 77.
skip() {
    log "SKIPPED: $*"
    exit "$SKIP"
}

now() { date +%s.%N; }
seconds_since() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }'; }

_apt_install() {
    [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null || return 1
    log "installing with apt: $*"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "$@" \
        >/dev/null 2>&1 && return 0
    apt-get update -q >/dev/null 2>&1 || return 1
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "$@" >/dev/null 2>&1
}

# Sets ENGINE (podman or docker), installing podman when neither works and we are root.
select_engine() {
    if [ -n "${SEXTANT_ENGINE:-}" ]; then
        ENGINE="$SEXTANT_ENGINE"
    elif command -v podman >/dev/null; then
        ENGINE=podman
    elif command -v docker >/dev/null && docker info >/dev/null 2>&1; then
        ENGINE=docker
    elif _apt_install podman buildah runc fuse-overlayfs slirp4netns uidmap debootstrap; then
        ENGINE=podman
    elif [ "$(id -u)" != 0 ]; then
        skip "neither podman nor a running docker, and not root to install podman"
    else
        skip "neither podman nor a running docker, and apt could not install podman"
    fi
    if [ "$ENGINE" = podman ] && [ -z "${CONTAINERS_CONF:-}" ]; then
        if command -v runc >/dev/null || _apt_install runc; then
            export CONTAINERS_CONF="$IMAGE_DIR/containers.conf"
        fi
    fi
    command -v "$ENGINE" >/dev/null || skip "$ENGINE is not installed"
    "$ENGINE" info >/dev/null 2>&1 || skip "'$ENGINE info' fails: the engine cannot run here"
}

# Sets INIT_ARGS: --init where the engine has its init binary (podman's is catatonit, a package
# that a --no-install-recommends podman lacks; installed with apt when root), else nothing: the
# service handles SIGTERM itself as PID 1 and starts no child processes to reap.
select_init() {
    INIT_ARGS=(--init)
    [ "$ENGINE" = podman ] || return 0
    local binary=/usr/libexec/podman/catatonit # podman's default init_path
    [ -x "$binary" ] && return 0
    _apt_install catatonit && [ -x "$binary" ] && return 0
    log "podman has no init binary (catatonit) and apt could not install it: running without --init"
    INIT_ARGS=()
}

image_exists() { "$ENGINE" image inspect "$1" >/dev/null 2>&1; }

image_size_mb() {
    "$ENGINE" image inspect --format '{{.Size}}' "$1" | awk '{ printf "%.0f", $1 / 1e6 }'
}
