#!/usr/bin/env bash
# Build the image, run it, wait for /readyz, POST the README's example (examples/scene.jpg and
# examples/camera.json to /v1/pose), check the poses (check_response.py), GET /v2/health/ready,
# a v2 model's metadata and /demo, then remove the container.
# Exit 0: passed; 77: this machine cannot build or run images (the reason is printed);
# anything else: the image is broken. SEXTANT_IMAGE_SKIP_OK=1 turns 77 into 0 (for .ci/run).
set -euo pipefail
# shellcheck source=deploy/image/common.sh
source "$(dirname "$0")/common.sh"

RESPONSE="$(mktemp)"
finish() {
    local rc=$?
    rm -f "$RESPONSE"
    if [ -n "${CONTAINER:-}" ]; then
        [ "$rc" = 0 ] || "$ENGINE" logs --tail 40 "$CONTAINER" >&2 || true
        "$ENGINE" rm --force "$CONTAINER" >/dev/null 2>&1 || true
    fi
    if [ "$rc" = "$SKIP" ] && [ -n "${SEXTANT_IMAGE_SKIP_OK:-}" ]; then
        exit 0
    fi
    exit "$rc"
}
trap finish EXIT

select_engine
select_init
command -v curl >/dev/null || skip "curl is not installed"
"$IMAGE_DIR/build.sh"

PORT="$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
BASE_URL="http://127.0.0.1:$PORT"
started="$(now)"
CONTAINER="$("$ENGINE" run --detach "${INIT_ARGS[@]}" --cpus 2 --memory 4g -p "127.0.0.1:$PORT:8080" \
    --read-only --tmpfs /tmp "$IMAGE" 2>"$RESPONSE")" || { cat "$RESPONSE" >&2; exit 1; }
# podman without systemd cannot time the HEALTHCHECK (it is run once by hand below)
grep -v 'systemd connection' "$RESPONSE" >&2 || true
log "started $IMAGE as ${CONTAINER:0:12} on $BASE_URL"

budget_s="${SEXTANT_READY_TIMEOUT_S:-180}"
until [ "$(curl -s -o /dev/null -w '%{http_code}' "$BASE_URL/readyz")" = 200 ]; do
    if [ "$("$ENGINE" inspect --format '{{.State.Running}}' "$CONTAINER")" != true ]; then
        log "the container exited before it was ready"
        exit 1
    fi
    if awk -v s="$(seconds_since "$started")" -v b="$budget_s" 'BEGIN { exit !(s > b) }'; then
        log "not ready within $budget_s s"
        exit 1
    fi
    sleep 0.5
done
log "ready $(seconds_since "$started") s after start"

curl -sS --fail-with-body -o "$RESPONSE" -F rgb=@"$REPO_ROOT/examples/scene.jpg" \
    -F camera="$(cat "$REPO_ROOT/examples/camera.json")" "$BASE_URL/v1/pose"
python3 "$IMAGE_DIR/check_response.py" "$RESPONSE" "$REPO_ROOT/examples/gt.json"
# the other faces of the service: the Open Inference Protocol and the demo page (package data)
for path in /v2/health/ready /v2/models/lmo-detector /demo; do
    code="$(curl -s -o "$RESPONSE" -w '%{http_code}' "$BASE_URL$path")"
    [ "$code" = 200 ] || { log "GET $path answered $code"; exit 1; }
done
grep -q '<title>Sextant demo</title>' "$RESPONSE" || { log "/demo is not the demo page"; exit 1; }
[ "$("$ENGINE" inspect --format '{{.Config.User}}' "$IMAGE")" = "10001:10001" ] \
    || { log "the image does not run as 10001:10001"; exit 1; }
# docker keeps it under Config, podman at the top
"$ENGINE" image inspect "$IMAGE" | python3 -c '
import json, sys
image = json.load(sys.stdin)[0]
check = image.get("Healthcheck") or (image.get("Config") or {}).get("Healthcheck") or {}
sys.exit(0 if "/healthz" in " ".join(check.get("Test", [])) else 1)' \
    || { log "the image lost its HEALTHCHECK"; exit 1; }
if [ "$ENGINE" = podman ]; then # the HEALTHCHECK's own command, run in the container
    "$ENGINE" healthcheck run "$CONTAINER" || { log "the HEALTHCHECK fails"; exit 1; }
fi
log "PASSED: $IMAGE serves the example"
