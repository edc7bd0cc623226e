"""Memory under concurrency: the decode budget admits what fits and answers the rest 503 with
Retry-After (before decoding anything), expired requests are never decoded, and the server's
memory comes back after a burst of decompression bombs."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest

from service.api.app import create_app
from service.testing.server import ServerProcess, free_port, start_server, stop, wait_ready
from service.testing.stores import Scenario
from tests.api.test_errors import assert_problem, form
from tests.conftest import make_settings, running_client

BOMB_SIDE = 4000  # a ~50 KB PNG that decodes to 48 MB
BUDGET_BYTES_PER_BOMB_PIXEL = 30  # limits.max_decoded_bytes: about four bombs at a time


def _bomb() -> bytes:
    return cv2.imencode(".png", np.zeros((BOMB_SIDE, BOMB_SIDE, 3), np.uint8))[1].tobytes()


async def test_a_full_decode_budget_is_503_with_retry_after(scenario: Scenario) -> None:
    app = create_app(make_settings(scenario.store, batching={"warmup": False}))
    budget = app.state.runtime.decode_budget
    async with running_client(app) as c:
        budget.acquire(budget.max_bytes - 1000)  # other requests' images
        try:
            r = await c.post("/v1/pose", **form(scenario))
            body = assert_problem(r, 503)
            assert int(r.headers["retry-after"]) >= 1 and "decode budget" in body["detail"]
        finally:
            budget.release(budget.max_bytes - 1000)
        assert (await c.post("/v1/pose", **form(scenario))).status_code == 200
        assert budget.in_flight == 0  # released after each request, refused ones included


async def test_an_expired_request_is_never_decoded(
    scenario: Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    import service.pipeline.query as query

    decoded: list[int] = []
    real = query.decode_rgb
    monkeypatch.setattr(query, "decode_rgb", lambda *a, **kw: decoded.append(1) or real(*a, **kw))
    app = create_app(make_settings(scenario.store, batching={"warmup": False}))
    async with running_client(app) as c:
        real_to_thread = asyncio.to_thread

        async def slow_to_thread(fn, *args, **kwargs):  # a request that waited for a thread
            await asyncio.sleep(0.3)
            return await real_to_thread(fn, *args, **kwargs)

        monkeypatch.setattr(asyncio, "to_thread", slow_to_thread)
        r = await c.post("/v1/pose", **form(scenario, timeout_ms="100"))
    assert "before decoding" in assert_problem(r, 504)["detail"]
    assert decoded == []


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError("no VmRSS")


async def _burst(url: str, files: dict, data: dict, n: int) -> list[httpx.Response]:
    limits = httpx.Limits(max_connections=n, max_keepalive_connections=0)
    async with httpx.AsyncClient(base_url=url, timeout=30.0, limits=limits) as c:
        return await asyncio.gather(*(c.post("/v1/pose", files=files, data=data) for _ in range(n)))


@pytest.fixture(scope="module")
def bomb_server(scenario: Scenario) -> Iterator[ServerProcess]:
    pixels = BOMB_SIDE * BOMB_SIDE
    proc = start_server(
        scenario.store,
        free_port(),
        SEXTANT_BATCHING__WARMUP="false",
        SEXTANT_LIMITS__MAX_PIXELS=str(pixels),
        SEXTANT_LIMITS__MAX_DECODED_BYTES=str(BUDGET_BYTES_PER_BOMB_PIXEL * pixels),
    )
    try:
        wait_ready(proc)
        yield proc
    finally:
        stop(proc)


class _RssSampler:
    """The server's RSS every 20 ms in a thread, while the block runs (at most 40 s)."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.samples: list[float] = []
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._done.is_set() and len(self.samples) < 2000:
            self.samples.append(_rss_mb(self.pid))
            time.sleep(0.02)

    def __enter__(self) -> _RssSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._done.set()
        self._thread.join(5)


@pytest.mark.live
@pytest.mark.slow
def test_a_burst_of_decompression_bombs_is_served_in_part_within_the_budget(
    bomb_server: ServerProcess, scenario: Scenario
) -> None:
    files = {"rgb": ("bomb.png", _bomb(), "image/png")}
    data = {"camera": json.dumps(scenario.camera), "timeout_ms": "20000"}
    assert asyncio.run(_burst(bomb_server.url, files, data, 1))[0].status_code == 200
    time.sleep(1.0)
    before = _rss_mb(bomb_server.pid)
    t0 = time.monotonic()
    with _RssSampler(bomb_server.pid) as rss:
        rs = asyncio.run(_burst(bomb_server.url, files, data, 64))
    took = time.monotonic() - t0
    statuses = [r.status_code for r in rs]
    assert set(statuses) <= {200, 503}, statuses  # no 504s, nothing unhandled
    assert statuses.count(200) >= 1, statuses
    assert all(int(r.headers["retry-after"]) >= 1 for r in rs if r.status_code == 503)
    time.sleep(1.5)  # the trim runs on its own thread once the budget drains
    after = _rss_mb(bomb_server.pid)
    peak = max(rss.samples, default=after)
    print(
        f"bombs: RSS {before:.0f} MB -> peak {peak:.0f} MB -> {after:.0f} MB after; "
        f"{statuses.count(200)} x 200, {statuses.count(503)} x 503 in {took:.1f} s"
    )
    # the budget bounds the peak (a few bombs decoding at once, plus the request bodies;
    # unbounded, 64 of them took > 3 GB) and the memory comes back
    budget_mb = BUDGET_BYTES_PER_BOMB_PIXEL * BOMB_SIDE**2 / 1e6
    assert peak - before < budget_mb + 250, (before, peak, after)
    assert after - before < 100, (before, peak, after)


@pytest.mark.live
@pytest.mark.slow
def test_memory_comes_back_after_bursts_of_mid_sized_images(
    bomb_server: ServerProcess, scenario: Scenario
) -> None:
    # 1500 x 1500 decodes to 6.75 MB: below glibc's mmap threshold, so freed images stay in
    # the arenas of the decoding threads unless trimmed (without the trim this grew by
    # ~110 MB a round on the dev machine; with it, ~40 MB once)
    rgb = np.random.default_rng(0).integers(0, 255, (1500, 1500, 3), dtype=np.uint8)
    files = {"rgb": ("mid.jpg", cv2.imencode(".jpg", rgb)[1].tobytes(), "image/jpeg")}
    data = {"camera": json.dumps(scenario.camera), "timeout_ms": "30000"}
    asyncio.run(_burst(bomb_server.url, files, data, 2))
    time.sleep(1.0)
    before = _rss_mb(bomb_server.pid)
    for _ in range(2):
        rs = asyncio.run(_burst(bomb_server.url, files, data, 32))
        assert {r.status_code for r in rs} <= {200, 503}
        time.sleep(2.5)  # trims are at least 2 s apart
    after = _rss_mb(bomb_server.pid)
    print(f"mid-sized: RSS {before:.0f} MB -> {after:.0f} MB after two bursts of 32")
    assert after - before < 90, (before, after)
