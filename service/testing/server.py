"""A real HTTP server in a subprocess, for the live tests and the benchmarks.

The server runs in its own process group (so that one signal also reaches the workers a server
such as LitServe forks) with its output in an anonymous temporary file (an unread pipe fills up
and stalls the server); :func:`read_log` reads it back.

    with serving(store) as url:                   # `sextant serve` with the test settings
        httpx.get(url + "/readyz")

    port = free_port()                             # any command that takes a port
    with running([python, "app.py", "--port", str(port)], port, ready_path="/health") as server:
        ...
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path

import httpx

__all__ = [
    "ServerFailed",
    "ServerProcess",
    "free_port",
    "launch",
    "read_log",
    "running",
    "sextant_command",
    "serving",
    "start_server",
    "stop",
    "wait_ready",
]

HOST = "127.0.0.1"
# what the tests run `sextant serve` with: one onnxruntime thread per session, so that a server
# and the test process beside it do not oversubscribe a small machine
TEST_ENV = {"SEXTANT_ONNX__INTRA_OP_THREADS": "1"}


class ServerFailed(RuntimeError):
    """The server exited, or did not become ready in time; the message ends with its log tail."""


class ServerProcess(subprocess.Popen[bytes]):
    """A server started by :func:`launch`: a ``Popen`` that knows its name, URL and log."""

    def __init__(
        self,
        cmd: Sequence[str],
        url: str,
        *,
        name: str,
        env: Mapping[str, str] | None = None,
        cwd: Path | None = None,
    ) -> None:
        self.name = name
        self.url = url
        self.log = tempfile.TemporaryFile(mode="a+b")  # noqa: SIM115 - lives as long as we do
        super().__init__(
            list(cmd),
            cwd=cwd,
            env={**os.environ, **(env or {})},
            stdout=self.log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )


def free_port(host: str = HOST) -> int:
    """A TCP port that was free a moment ago on ``host``."""
    with socket.socket() as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def sextant_command(store: Path, port: int, host: str = HOST) -> list[str]:
    """``sextant serve`` on ``host:port`` with ``store``, run by this interpreter."""
    return [
        sys.executable,
        "-m",
        "service.cli",
        "serve",
        "--host",
        host,
        "--port",
        str(port),
        "--store",
        str(store),
    ]


def launch(
    cmd: Sequence[str],
    port: int,
    *,
    env: Mapping[str, str] | None = None,
    cwd: Path | None = None,
    host: str = HOST,
    name: str | None = None,
) -> ServerProcess:
    """Start ``cmd`` (a server listening on ``host:port``) with ``env`` over this environment;
    ``name`` is what errors call it."""
    return ServerProcess(cmd, f"http://{host}:{port}", name=name or "server", env=env, cwd=cwd)


def start_server(store: Path, port: int, **env: str) -> ServerProcess:
    """``sextant serve`` on ``port`` with :data:`TEST_ENV` and ``env`` (``SEXTANT_*`` settings)."""
    return launch(sextant_command(store, port), port, env={**TEST_ENV, **env}, name="sextant")


def read_log(server: ServerProcess) -> bytes:
    """The server's stdout and stderr so far."""
    # the file is opened for appending, so moving our offset never moves the server's writes
    server.log.seek(0)
    return server.log.read()


def _failure(server: ServerProcess, what: str) -> ServerFailed:
    tail = read_log(server)[-2000:].decode(errors="replace").rstrip()
    return ServerFailed(f"{server.name} {what}" + (f":\n{tail}" if tail else ""))


def wait_ready(
    server: ServerProcess, path: str = "/readyz", timeout_s: float = 60.0, poll_s: float = 0.2
) -> None:
    """Poll ``path`` until it answers 200; :class:`ServerFailed` if the server exits first or
    ``timeout_s`` passes."""
    end = time.monotonic() + timeout_s
    while True:
        if server.poll() is not None:
            raise _failure(server, f"exited with {server.returncode}")
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(server.url + path, timeout=1.0).status_code == 200:
                return
        if time.monotonic() > end:
            raise _failure(server, f"not ready after {timeout_s:g} s")
        time.sleep(poll_s)


def _signal_group(server: ServerProcess, sig: signal.Signals) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(server.pid, sig)


def stop(server: ServerProcess, grace_s: float = 20.0) -> int:
    """SIGTERM to the server's process group, SIGKILL after ``grace_s``; its exit code."""
    _signal_group(server, signal.SIGTERM)
    try:
        return server.wait(grace_s)
    except subprocess.TimeoutExpired:
        _signal_group(server, signal.SIGKILL)
        return server.wait(10.0)


@contextlib.contextmanager
def paused(servers: Iterable[ServerProcess]) -> Iterator[None]:
    """SIGSTOP the process groups of ``servers`` for the block, SIGCONT after: servers side by
    side on one machine then take no CPU from the one being measured (LitServe's idle worker
    processes poll their queues: ~4% of a core here)."""
    held = list(servers)
    for server in held:
        _signal_group(server, signal.SIGSTOP)
    try:
        yield
    finally:
        for server in held:
            _signal_group(server, signal.SIGCONT)


@contextlib.contextmanager
def running(
    cmd: Sequence[str],
    port: int,
    *,
    ready_path: str = "/readyz",
    timeout_s: float = 60.0,
    grace_s: float = 20.0,
    env: Mapping[str, str] | None = None,
    cwd: Path | None = None,
    name: str | None = None,
) -> Iterator[ServerProcess]:
    """:func:`launch`, then :func:`wait_ready` on ``ready_path``; :func:`stop` after the block."""
    server = launch(cmd, port, env=env, cwd=cwd, name=name)
    try:
        wait_ready(server, ready_path, timeout_s)
        yield server
    finally:
        stop(server, grace_s)


@contextlib.contextmanager
def serving(store: Path, **env: str) -> Iterator[str]:
    """``sextant serve`` with :data:`TEST_ENV` and ``env`` on a free port, ready; yields its URL."""
    port = free_port()
    cmd = sextant_command(store, port)
    with running(cmd, port, env={**TEST_ENV, **env}, name="sextant") as server:
        yield server.url
