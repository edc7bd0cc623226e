#!/usr/bin/env bash
# Debian's chromium and chromium-driver, for the demo page's browser test (tests/api/test_demo.py).
# Installed with apt when missing and we are root. Never fails: without them the browser test
# is skipped, and pytest prints why.
set -uo pipefail
PACKAGES=(chromium chromium-driver fonts-liberation)
say() { printf '[chromium] %s\n' "$*"; }

if command -v chromium >/dev/null && command -v chromedriver >/dev/null; then
    say "present: $(chromium --version 2>/dev/null | head -n 1)"
    exit 0
fi
if [ "$(id -u)" != 0 ] || ! command -v apt-get >/dev/null; then
    say "missing, and installing it needs root and apt: the browser test will be skipped"
    exit 0
fi
install() {
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends "${PACKAGES[@]}" \
        >/dev/null 2>&1
}
say "installing ${PACKAGES[*]} with apt"
if install || { apt-get update -q >/dev/null 2>&1 && install; }; then
    say "installed: $(chromium --version 2>/dev/null | head -n 1)"
else
    say "apt could not install it (no mirror?): the browser test will be skipped"
fi
exit 0
