"""The server launcher shared by the live tests and the benchmarks, and the package boundary."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from service.testing.server import (
    ServerFailed,
    free_port,
    launch,
    paused,
    read_log,
    running,
    stop,
    wait_ready,
)


def _states(server: subprocess.Popen[bytes]) -> set[str]:
    """The run states (``/proc/PID/stat`` field 3) of the server and its child."""
    pids = [server.pid, *map(int, Path(f"/proc/{server.pid}/task/{server.pid}/children")
                             .read_text().split())]  # fmt: skip
    return {Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[0] for p in pids}


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_paused_servers_stop_with_their_children_and_go_on_after() -> None:
    # a parent with one child process, as LitServe's server and its worker
    code = "import subprocess, sys, time; subprocess.Popen([sys.executable, '-c', " \
        "'import time; time.sleep(60)']); time.sleep(60)"  # fmt: skip
    server = launch([sys.executable, "-c", code], free_port(), name="pair")
    try:
        deadline = time.monotonic() + 20
        while len(Path(f"/proc/{server.pid}/task/{server.pid}/children").read_text().split()) < 1:
            assert time.monotonic() < deadline, "the child did not start"
            time.sleep(0.05)
        assert "T" not in _states(server)
        with paused([server]):
            time.sleep(0.2)
            assert _states(server) == {"T"}
        time.sleep(0.2)
        assert "T" not in _states(server)
    finally:
        stop(server, grace_s=5.0)


def test_a_server_that_exits_fails_with_its_log_tail() -> None:
    cmd = [sys.executable, "-c", "print('cannot load the store'); raise SystemExit(3)"]
    server = launch(cmd, free_port(), name="broken")
    with pytest.raises(ServerFailed, match=r"broken exited with 3:\ncannot load the store"):
        wait_ready(server, timeout_s=30.0)
    assert b"cannot load the store" in read_log(server)


def test_a_server_that_never_answers_times_out_and_is_stopped() -> None:
    server = launch([sys.executable, "-c", "import time; time.sleep(60)"], free_port())
    try:
        with pytest.raises(ServerFailed, match="not ready after 0.5 s"):
            wait_ready(server, timeout_s=0.5, poll_s=0.1)
    finally:
        assert stop(server, grace_s=10.0) != 0  # killed by SIGTERM
    assert server.poll() is not None


@pytest.mark.live
def test_running_waits_for_ready_and_stops_the_server() -> None:
    port = free_port()
    cmd = [sys.executable, "-m", "http.server", str(port), "--bind", "127.0.0.1"]
    with running(cmd, port, ready_path="/", timeout_s=30.0) as server:
        assert httpx.get(server.url + "/", timeout=5.0).status_code == 200
    assert server.returncode is not None


def test_the_service_never_imports_the_test_fixtures() -> None:
    # service.testing needs onnx (a test extra): the runtime image must not reach it
    code = (
        "import sys, service.api.app, service.cli, service.inprocess; "
        "print(sorted(m for m in sys.modules "
        "if m.startswith('service.testing') or m.split('.')[0] == 'onnx'))"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]"
