#!/usr/bin/env bash
# The Dockerfile's base images, printed as "BUILD_BASE RUNTIME_BASE" on stdout.
#
# python:3.11-slim for both stages when it can be pulled (or SEXTANT_PYTHON_IMAGE names one).
# Without a registry, both are bootstrapped from the Debian mirror apt is configured with:
#   build:   debootstrap --variant=minbase --include=python3,python3-venv,python3-pip,...
#   runtime: the same tree without pip/venv/setuptools, docs, locales and apt's lists
# and imported under local tags; they are reused until SEXTANT_BASE_REFRESH=1.
set -euo pipefail
# shellcheck source=deploy/image/common.sh
source "$(dirname "$0")/common.sh"
[ -n "${ENGINE:-}" ] || select_engine

SUITE=bookworm # Debian 12: Python 3.11, as python:3.11-slim
PACKAGES=python3,python3-venv,python3-pip,ca-certificates
BUILD_ONLY=(python3-pip python3-venv python3.11-venv python3-pip-whl python3-setuptools-whl
    python3-setuptools python3-wheel python3-pkg-resources python3-distutils python3-lib2to3)

if [ -n "${SEXTANT_PYTHON_IMAGE:-}" ]; then
    echo "$SEXTANT_PYTHON_IMAGE ${SEXTANT_RUNTIME_IMAGE:-$SEXTANT_PYTHON_IMAGE}"
    exit 0
fi
if image_exists "$OFFICIAL_BASE" \
    || timeout "${SEXTANT_PULL_TIMEOUT_S:-60}" "$ENGINE" pull -q "$OFFICIAL_BASE" >/dev/null 2>&1; then
    echo "$OFFICIAL_BASE $OFFICIAL_BASE"
    exit 0
fi
log "cannot pull $OFFICIAL_BASE: the base comes from Debian packages instead"
if [ -z "${SEXTANT_BASE_REFRESH:-}" ] && image_exists "$LOCAL_BASE" \
    && image_exists "$LOCAL_RUNTIME_BASE"; then
    log "reusing $LOCAL_BASE and $LOCAL_RUNTIME_BASE (SEXTANT_BASE_REFRESH=1 rebuilds them)"
    echo "$LOCAL_BASE $LOCAL_RUNTIME_BASE"
    exit 0
fi

# The mirror apt uses for the suite (never a name written here): apt's own view of its sources.
debian_mirror() {
    if [ -n "${SEXTANT_DEBIAN_MIRROR:-}" ]; then
        echo "$SEXTANT_DEBIAN_MIRROR"
        return
    fi
    command -v apt-get >/dev/null || return 0
    # shellcheck disable=SC2016  # $(...) is apt's format syntax, not the shell's
    apt-get indextargets --format '$(REPO_URI) $(RELEASE)' 'Created-By: Packages' 2>/dev/null \
        | awk -v suite="$SUITE" '$2 == suite { print $1; exit }'
}

[ "$(id -u)" = 0 ] || skip "debootstrap needs root (and $OFFICIAL_BASE cannot be pulled)"
command -v debootstrap >/dev/null || _apt_install debootstrap \
    || skip "debootstrap is missing and apt cannot install it"
MIRROR="$(debian_mirror)"
[ -n "$MIRROR" ] || skip "apt has no Debian $SUITE source to bootstrap the base from"

ROOTFS="$(mktemp -d "${TMPDIR:-/var/tmp}/sextant-rootfs.XXXXXX")"
trap 'rm -rf "$ROOTFS" "$ROOTFS.log"' EXIT
started="$(now)"
log "debootstrap $SUITE from $MIRROR"
if ! debootstrap --variant=minbase --include="$PACKAGES" "$SUITE" "$ROOTFS" "$MIRROR" \
    >"$ROOTFS.log" 2>&1; then
    tail -n 20 "$ROOTFS.log" >&2
    rm -f "$ROOTFS.log"
    skip "debootstrap from $MIRROR failed (is the mirror reachable?)"
fi
rm -f "$ROOTFS.log"
log "debootstrap took $(seconds_since "$started") s"

# python:3.11-slim's layout: the Dockerfile calls `python`, the venv links to /usr/local/bin
ln -sf /usr/bin/python3 "$ROOTFS/usr/local/bin/python"
rm -rf "$ROOTFS"/var/cache/apt/* "$ROOTFS"/var/lib/apt/lists/* "$ROOTFS"/var/log/*

import_tree() { # TAG: the tree as a single-layer image
    tar -C "$ROOTFS" -c . | "$ENGINE" import \
        --change 'ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
        --change 'ENV LANG=C.UTF-8' \
        --change 'CMD ["python3"]' - "$1" >/dev/null 2>"$ROOTFS.log" \
        || { cat "$ROOTFS.log" >&2; exit 1; }
}
import_tree "$LOCAL_BASE"
chroot "$ROOTFS" dpkg --purge "${BUILD_ONLY[@]}" >/dev/null
rm -rf "$ROOTFS"/usr/share/doc/* "$ROOTFS"/usr/share/man/* "$ROOTFS"/usr/share/info/* \
    "$ROOTFS"/usr/share/locale/* "$ROOTFS"/var/cache/debconf/*-old "$ROOTFS"/var/log/*
import_tree "$LOCAL_RUNTIME_BASE"
log "base images $LOCAL_BASE ($(image_size_mb "$LOCAL_BASE") MB)," \
    "$LOCAL_RUNTIME_BASE ($(image_size_mb "$LOCAL_RUNTIME_BASE") MB)" \
    "in $(seconds_since "$started") s"
echo "$LOCAL_BASE $LOCAL_RUNTIME_BASE"
