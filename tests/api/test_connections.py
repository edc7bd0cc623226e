"""Slow and idle clients against a real server (`sextant serve`, loopback, short timeouts): each
is cut off by its own timeout, and a flood of them does not keep /healthz from answering.

Every loop here is bounded and every socket has a timeout; the whole module runs in ~10 s.
"""

from __future__ import annotations

import contextlib
import json
import socket
import time
from collections.abc import Iterator

import httpx
import pytest

from service.testing.server import ServerProcess, free_port, start_server, stop, wait_ready
from service.testing.stores import Scenario

pytestmark = pytest.mark.live

HEADER_S = 1.0
BODY_S = 1.5
KEEP_ALIVE_S = 0.8
MAX_CONNECTIONS = 24
SLACK_S = 1.5


@pytest.fixture(scope="module")
def server(scenario: Scenario) -> Iterator[ServerProcess]:
    proc = start_server(
        scenario.store,
        free_port(),
        SEXTANT_BATCHING__WARMUP="false",
        SEXTANT_HTTP__HEADER_TIMEOUT_S=str(HEADER_S),
        SEXTANT_HTTP__BODY_TIMEOUT_S=str(BODY_S),
        SEXTANT_HTTP__KEEP_ALIVE_TIMEOUT_S=str(KEEP_ALIVE_S),
        SEXTANT_HTTP__MAX_CONNECTIONS=str(MAX_CONNECTIONS),
        SEXTANT_HTTP__MAX_HEADER_BYTES="4096",
    )
    try:
        wait_ready(proc)
        yield proc
    finally:
        stop(proc)


def _connect(server: ServerProcess) -> socket.socket:
    host, port = server.url.removeprefix("http://").split(":")
    sock = socket.create_connection((host, int(port)), timeout=5)
    sock.settimeout(HEADER_S + BODY_S + KEEP_ALIVE_S + 2 * SLACK_S)
    return sock


def _read_until_closed(sock: socket.socket, limit_s: float) -> tuple[bytes, float]:
    """Everything the server sends until it closes (or ``limit_s``), and when it closed."""
    t0 = time.monotonic()
    data = b""
    with contextlib.suppress(ConnectionResetError):
        while time.monotonic() - t0 < limit_s:
            chunk = sock.recv(65536)
            if not chunk:
                break
            data += chunk
    return data, time.monotonic() - t0


def _read_response(sock: socket.socket) -> bytes:
    """One whole response (its headers and its Content-Length body)."""
    data = b""
    while b"\r\n\r\n" not in data:
        chunk = sock.recv(65536)
        if not chunk:
            return data
        data += chunk
    head, body = data.split(b"\r\n\r\n", 1)
    length = next(
        int(line.split(b":")[1])
        for line in head.split(b"\r\n")
        if line.lower().startswith(b"content-length:")
    )
    while len(body) < length:
        chunk = sock.recv(65536)
        if not chunk:
            break
        body += chunk
    return head + b"\r\n\r\n" + body


def _trickle_until_closed(sock: socket.socket, payload: bytes, every_s: float) -> float:
    """Send ``payload`` a byte per ``every_s``; seconds until the server stops taking them."""
    t0 = time.monotonic()
    try:
        for byte in payload:
            sock.sendall(bytes([byte]))
            time.sleep(every_s)
            if time.monotonic() - t0 > 4 * (HEADER_S + BODY_S):
                break
    except (BrokenPipeError, ConnectionResetError):
        pass
    return time.monotonic() - t0


def test_a_connection_that_sends_nothing_is_closed(server: ServerProcess) -> None:
    with _connect(server) as sock:
        data, after = _read_until_closed(sock, HEADER_S + 2 * SLACK_S)
    assert data == b"" and HEADER_S - 0.2 < after < HEADER_S + SLACK_S


def test_headers_sent_a_byte_at_a_time_are_cut_off(server: ServerProcess) -> None:
    # each byte would have restarted uvicorn's own keep-alive timer
    head = b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Slow: " + b"a" * 200
    with _connect(server) as sock:
        took = _trickle_until_closed(sock, head, every_s=0.05)
        sock.settimeout(SLACK_S)
        data, _ = _read_until_closed(sock, SLACK_S)
    assert took < HEADER_S + SLACK_S and b"200 OK" not in data


def test_oversized_headers_are_431(server: ServerProcess) -> None:
    with _connect(server) as sock:
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Big: " + b"a" * 8000)
        data, _ = _read_until_closed(sock, SLACK_S)
    assert data.startswith(b"HTTP/1.1 431")


def test_a_body_sent_a_byte_at_a_time_is_408(server: ServerProcess, scenario: Scenario) -> None:
    body = b"x" * 2000
    head = (
        b"POST /v1/pose HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
        b"Content-Length: %d\r\n\r\n" % len(body)
    )
    with _connect(server) as sock:
        sock.sendall(head)
        took = _trickle_until_closed(sock, body, every_s=0.05)
        sock.settimeout(SLACK_S)
        data, _ = _read_until_closed(sock, SLACK_S)
    assert data.startswith(b"HTTP/1.1 408"), data[:200]
    assert b"application/problem+json" in data and b"connection: close" in data.lower()
    problem = json.loads(data.split(b"\r\n\r\n", 1)[1])
    assert problem["field"] == "body" and problem["status"] == 408
    assert took < BODY_S + SLACK_S


def test_a_body_nobody_reads_is_cut_off_too(server: ServerProcess) -> None:
    # /healthz answers at once without reading; the body keeps trickling
    head = b"POST /healthz HTTP/1.1\r\nHost: x\r\nContent-Length: 5000\r\n\r\n"
    with _connect(server) as sock:
        sock.sendall(head)
        took = _trickle_until_closed(sock, b"y" * 5000, every_s=0.05)
    assert took < BODY_S + 1.0 + SLACK_S


def test_an_idle_keep_alive_connection_is_closed_and_trickling_does_not_hold_it(
    server: ServerProcess,
) -> None:
    with _connect(server) as sock:
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        assert _read_response(sock).startswith(b"HTTP/1.1 200")
        data, after = _read_until_closed(sock, KEEP_ALIVE_S + 2 * SLACK_S)
        assert data == b"" and after < KEEP_ALIVE_S + SLACK_S
    with _connect(server) as sock:
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        assert _read_response(sock).startswith(b"HTTP/1.1 200")
        # blank lines between requests are skipped by the parser, and used to reset the timer
        took = _trickle_until_closed(sock, b"\r\n" * 200, every_s=0.1)
    assert took < KEEP_ALIVE_S + HEADER_S + SLACK_S


def test_a_flood_of_idle_connections_does_not_keep_healthz_out(server: ServerProcess) -> None:
    flood = [_connect(server) for _ in range(3 * MAX_CONNECTIONS)]
    try:
        for sock in flood[: MAX_CONNECTIONS // 2]:  # some half-way through their headers
            sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")
        time.sleep(0.2)
        t0 = time.monotonic()
        for _ in range(5):
            r = httpx.get(server.url + "/healthz", timeout=2.0)
            assert r.status_code == 200
        assert time.monotonic() - t0 < 2.0
        metrics = httpx.get(server.url + "/metrics", timeout=2.0).text
        assert 'sextant_connections_closed_total{reason="evicted"}' in metrics
    finally:
        for sock in flood:
            sock.close()
