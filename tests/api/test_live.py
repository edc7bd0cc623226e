"""One real uvicorn server on a free port: serve, answer, drain on SIGTERM and exit 0."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

import httpx
import pytest

from tests.support.onnx_graphs import yolov8_detector
from tests.support.stores import DET_INPUT, Scenario, detection_box

pytestmark = pytest.mark.live


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_server(store: Path, port: int, **env: str) -> subprocess.Popen[bytes]:
    """``sextant serve`` in a subprocess; its log goes to a file (an unread pipe fills up and
    stalls the server), readable with ``read_log(proc)``."""
    log = tempfile.TemporaryFile()  # noqa: SIM115 - lives as long as the process
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "service.cli",
            "serve",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--store",
            str(store),
        ],
        env={**os.environ, "SEXTANT_ONNX__INTRA_OP_THREADS": "1", **env},
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    _LOGS[proc.pid] = log
    return proc


_LOGS: dict[int, IO[bytes]] = {}


def read_log(proc: subprocess.Popen[bytes]) -> bytes:
    log = _LOGS[proc.pid]
    log.seek(0)
    return log.read()


def wait_ready(url: str, proc: subprocess.Popen[bytes], timeout_s: float = 60.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if proc.poll() is not None:
            raise AssertionError(f"server exited: {read_log(proc).decode()}")
        try:
            if httpx.get(url + "/readyz", timeout=1.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    raise AssertionError("server did not become ready")


@contextmanager
def serving(store: Path, **env: str) -> Iterator[str]:
    """``sextant serve`` on a free port, ready; yields its URL and stops it afterwards."""
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    proc = start_server(store, port, **env)
    try:
        wait_ready(url, proc)
        yield url
    finally:
        if proc.poll() is None:
            proc.terminate()
        proc.wait(20)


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
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    # a slow detector (same answers) keeps the requests in flight when SIGTERM comes
    store = tmp_path / "store"
    shutil.copytree(scenario.store, store)
    box_in, _ = detection_box()
    yolov8_detector(
        store / "models/det/1/model.onnx", DET_INPUT, box_in[None], [0], 1, busy_matmuls=80
    )
    proc = start_server(
        store,
        port,
        SEXTANT_SHUTDOWN_GRACE_S="10",
        SEXTANT_BATCHING__WARMUP="false",
    )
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
        wait_in_flight(url, at_least=4 + 1)  # the four, and the /metrics request itself
        proc.send_signal(signal.SIGTERM)
        for t in threads:
            t.join(15)
        assert proc.wait(20) == 0
        assert len(results) == 4 and all(code == 200 for code in results), results
        assert b"stopped" in read_log(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_bad_store_exits_non_zero(tmp_path: Path) -> None:
    (tmp_path / "models/det/1").mkdir(parents=True)
    (tmp_path / "models/det/manifest.json").write_text("{}")
    proc = start_server(tmp_path, free_port())
    assert proc.wait(60) != 0
    assert b"manifest.json" in read_log(proc)
