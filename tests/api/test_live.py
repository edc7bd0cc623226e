"""One real uvicorn server on a free port: serve, answer, drain on SIGTERM and exit 0."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest

from tests.support.stores import Scenario

pytestmark = pytest.mark.live


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_server(store: Path, port: int, **env: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--host", "127.0.0.1", "--port", str(port),
         "--store", str(store)],
        env={**os.environ, "SEXTANT_ONNX__INTRA_OP_THREADS": "1", **env},
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )


def wait_ready(url: str, proc: subprocess.Popen[bytes], timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise AssertionError(f"server exited: {proc.stdout.read().decode()}")  # type: ignore[union-attr]
        try:
            if httpx.get(url + "/readyz", timeout=1.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise AssertionError("server did not become ready")


def test_live_server_serves_and_drains_on_sigterm(scenario: Scenario) -> None:
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    # batches wait 400 ms for company, so requests are surely in flight when SIGTERM comes
    proc = start_server(scenario.store, port, SEXTANT_SHUTDOWN_GRACE_S="5",
                        SEXTANT_BATCHING__MAX_DELAY_MS="400", SEXTANT_BATCHING__MAX_BATCH_SIZE="8")
    try:
        wait_ready(url, proc)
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
        time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        for t in threads:
            t.join(15)
        assert proc.wait(20) == 0
        assert all(code == 200 for code in results), results
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_bad_store_exits_non_zero(tmp_path: Path) -> None:
    (tmp_path / "models/det/1").mkdir(parents=True)
    (tmp_path / "models/det/manifest.json").write_text("{}")
    proc = start_server(tmp_path, free_port())
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode != 0
    assert b"manifest.json" in out
