"""One real uvicorn server on a free port: serve, answer, drain on SIGTERM and exit 0."""

from __future__ import annotations

import json
import shutil
import signal
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import httpx
import pytest

from service.testing.onnx_graphs import DetectorAnswer, yolov8_detector
from service.testing.server import free_port, read_log, start_server, stop, wait_ready
from service.testing.stores import DET_INPUT, Scenario, detection_box

pytestmark = pytest.mark.live


def wait_in_flight(url: str, at_least: int, timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        text = httpx.get(url + "/metrics", timeout=2.0).text
        line = next(ln for ln in text.splitlines() if ln.startswith("sextant_requests_in_flight"))
        if float(line.split()[-1]) >= at_least:
            return
        time.sleep(0.005)
    raise AssertionError(f"never {at_least} requests in flight")


def test_live_server_serves_and_drains_on_sigterm(scenario: Scenario, tmp_path: Path) -> None:
    # a slow detector (same answers) keeps the requests in flight when SIGTERM comes
    store = tmp_path / "store"
    shutil.copytree(scenario.store, store)
    box_in, _ = detection_box()
    slow = DetectorAnswer(DET_INPUT, box_in[None], [0])
    yolov8_detector(store / "models/det/1/model.onnx", slow, busy_matmuls=240)
    proc = start_server(
        store,
        free_port(),
        SEXTANT_SHUTDOWN_GRACE_S="10",
        SEXTANT_BATCHING__WARMUP="false",
    )
    url = proc.url
    try:
        wait_ready(proc)
        files = {"rgb": ("a.png", scenario.rgb_png, "image/png")}
        data = {"camera": json.dumps(scenario.camera)}
        r = httpx.post(url + "/v1/pose", files=files, data=data, timeout=10)
        assert r.status_code == 200 and len(r.json()["poses"]) == 1
        # an in-flight request must complete although SIGTERM arrives while it runs
        results: list[int] = []

        def slow_request() -> None:
            rr = httpx.post(url + "/v1/pose", files=files, data=data, timeout=10)
            results.append(rr.status_code)

        threads = [threading.Thread(target=slow_request) for _ in range(4)]
        for t in threads:
            t.start()
        wait_in_flight(url, at_least=4 + 1)  # the four, and the /metrics request itself
        proc.send_signal(signal.SIGTERM)
        for t in threads:
            t.join(15)
        assert proc.wait(20) == 0
        assert len(results) == 4 and all(code == 200 for code in results), results
        assert b"stopped" in read_log(proc)
    finally:
        stop(proc)


def test_bad_store_exits_non_zero(tmp_path: Path) -> None:
    (tmp_path / "models/det/1").mkdir(parents=True)
    (tmp_path / "models/det/manifest.json").write_text("{}")
    proc = start_server(tmp_path, free_port())
    assert proc.wait(60) != 0
    assert b"manifest.json" in read_log(proc)


class _HangingImages(BaseHTTPRequestHandler):
    def do_GET(self) -> None:  # noqa: N802 - the stdlib's name
        time.sleep(8)  # longer than the shutdown grace

    def log_message(self, *args: object) -> None:
        pass


def test_a_request_still_running_when_the_grace_ends_gets_a_problem(
    scenario: Scenario,
) -> None:
    images = ThreadingHTTPServer(("127.0.0.1", 0), _HangingImages)
    images.daemon_threads = True
    threading.Thread(target=images.serve_forever, daemon=True).start()
    image_port = images.server_address[1]
    proc = start_server(
        scenario.store,
        free_port(),
        SEXTANT_SHUTDOWN_GRACE_S="1",
        SEXTANT_BATCHING__WARMUP="false",
        SEXTANT_FETCH__ALLOW_NETWORKS='["127.0.0.0/8"]',
        SEXTANT_FETCH__ALLOW_PORTS=f"[{image_port}]",
    )
    try:
        wait_ready(proc)
        results: list[httpx.Response] = []
        body = {"rgb_url": f"http://127.0.0.1:{image_port}/x.png", "camera": scenario.camera}
        request = threading.Thread(
            target=lambda: results.append(httpx.post(proc.url + "/v1/pose", json=body, timeout=15))
        )
        request.start()
        wait_in_flight(proc.url, at_least=2)
        proc.send_signal(signal.SIGTERM)
        request.join(15)
        assert proc.wait(20) == 0
        (r,) = results
        assert r.status_code == 503 and r.headers["content-type"] == "application/problem+json"
        assert r.json()["type"] == "/problems/shutting-down" and "retry-after" in r.headers
    finally:
        stop(proc)
        images.shutdown()
        images.server_close()
