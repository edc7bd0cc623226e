"""Faults: a hanging model, a client that goes away, a corrupt store, leaked upload files."""

from __future__ import annotations

import asyncio
import gc
import logging
import os
import shutil
import threading
from pathlib import Path
from typing import Any

import httpx
import pytest

from service.api.app import create_app
from service.errors import ManifestError, StoreError
from service.store.loader import onnx_session_factory
from service.testing.server import free_port, read_log, start_server
from service.testing.stores import Scenario
from tests.api.asgi import pose_scope, sent_by
from tests.api.test_errors import assert_problem, form
from tests.conftest import make_settings, running_client

POSE_2D = "pose-keypoints2d"


class CountingSession:
    """Wraps a real session: counts calls and rows; the first ``hold_calls`` calls block on a gate.

    ``entered`` is set when a call has begun, so a test knows the model is busy.
    """

    def __init__(self, inner: Any, hold_calls: int = 0, hold_s: float = 10.0) -> None:
        self.inner = inner
        self.inputs, self.outputs = inner.inputs, inner.outputs
        self.hold_calls, self.hold_s = hold_calls, hold_s
        self.gate, self.entered = threading.Event(), threading.Event()
        self.calls, self.rows = 0, 0
        self._lock = threading.Lock()

    def run(self, feeds: dict[str, Any]) -> Any:
        with self._lock:
            self.calls += 1
            self.rows += int(next(iter(feeds.values())).shape[0])
            held = self.calls <= self.hold_calls
        self.entered.set()
        if held:
            self.gate.wait(self.hold_s)
        return self.inner.run(feeds)


def counting_factory(model: str, **kwargs: Any) -> tuple[Any, dict[str, CountingSession]]:
    real = onnx_session_factory(1, 1)
    made: dict[str, CountingSession] = {}

    def make(path: Path) -> Any:
        session = real(path)
        if f"/{model}/" in str(path):
            made[model] = CountingSession(session, **kwargs)
            return made[model]
        return session

    return make, made


async def test_a_hanging_model_fails_only_its_requests_and_the_worker_recovers(
    scenario: Scenario, caplog: pytest.LogCaptureFixture
) -> None:
    factory, made = counting_factory(POSE_2D, hold_calls=1)
    app = create_app(
        make_settings(scenario.store, batching={"warmup": False}), session_factory=factory
    )
    # the worker gives a model call 0.3 s before it abandons the thread and starts a fresh one
    app.state.runtime.workers[POSE_2D].call_timeout_s = 0.3
    try:
        async with running_client(app) as c:
            hung = asyncio.ensure_future(c.post("/v1/pose", **form(scenario)))
            await asyncio.to_thread(made[POSE_2D].entered.wait, 5)
            # another pipeline's pose model is not blocked by the hung one
            other = await c.post("/v1/pose", **form(scenario, pipeline="test-vectorfield"))
            assert other.status_code == 200, other.text
            body = assert_problem(await hung, 504)
            assert POSE_2D in body["detail"]
            # the next request on the same model is served by the replacement thread
            again = await c.post("/v1/pose", **form(scenario))
            assert again.status_code == 200, again.text
            assert len(again.json()["poses"]) == 1
    finally:
        made[POSE_2D].gate.set()
    assert any("hung" in r.getMessage() for r in caplog.records)


async def _raw_request(
    app: Any, content: bytes, headers: httpx.Headers, disconnect: asyncio.Event
) -> list[dict[str, Any]]:
    """One ASGI call whose client sends the body, then goes away when ``disconnect`` is set."""
    scope = pose_scope([(k.lower(), v) for k, v in headers.raw])
    sent_body = False

    async def receive() -> dict[str, Any]:
        nonlocal sent_body
        if not sent_body:
            sent_body = True
            return {"type": "http.request", "body": content, "more_body": False}
        await disconnect.wait()
        return {"type": "http.disconnect"}

    return await sent_by(app, scope, receive)


async def test_a_client_that_goes_away_has_its_queued_crops_dropped(
    scenario: Scenario, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO)
    factory, made = counting_factory(POSE_2D, hold_calls=1)
    app = create_app(
        # one batch at a time: the second request's crop waits in the queue
        make_settings(
            scenario.store, batching={"warmup": False, "max_batch_size": 1, "concurrency": 1}
        ),
        session_factory=factory,
    )
    pose = app.state.runtime.workers[POSE_2D]
    async with running_client(app) as c:
        busy = asyncio.ensure_future(c.post("/v1/pose", **form(scenario)))
        await asyncio.to_thread(made[POSE_2D].entered.wait, 5)
        # the pose model is busy with the first request; the second one's crop queues behind it
        req = c.build_request("POST", "/v1/pose", **form(scenario))
        disconnect = asyncio.Event()
        gone = asyncio.ensure_future(_raw_request(app, req.read(), req.headers, disconnect))
        for _ in range(500):
            if pose.depth >= 1:
                break
            await asyncio.sleep(0.01)
        assert pose.depth == 1
        disconnect.set()
        messages = await gone
        made[POSE_2D].gate.set()
        first = await busy
    assert first.status_code == 200
    assert messages[0]["status"] == 499  # nobody reads it; what matters is what did not run
    assert made[POSE_2D].calls == 1 and made[POSE_2D].rows == 1
    # its own outcome in the metrics, not a 504; logged at info, not as an error
    text = app.state.metrics.render().decode()
    assert 'sextant_requests_total{route="/v1/pose",status="499"} 1.0' in text
    assert 'status="504"' not in text
    gone_records = [r for r in caplog.records if "went away" in r.getMessage()]
    assert gone_records and all(r.levelname == "INFO" for r in gone_records)
    assert not [r for r in caplog.records if r.levelname == "ERROR"]


def _broken_store(scenario: Scenario, root: Path, mode: str) -> Path:
    store = root / "store"
    shutil.copytree(scenario.store, store)
    model = store / f"models/{POSE_2D}/1/model.onnx"
    if mode == "corrupt":
        model.write_bytes(b"this is not a protobuf" * 8)
    elif mode == "empty":
        model.write_bytes(b"")
    else:  # a valid graph that does not match the manifest: the detector's
        shutil.copy(store / "models/det/1/model.onnx", model)
    return store


@pytest.mark.parametrize(
    "mode,error,needle",
    [
        ("corrupt", StoreError, "cannot load the model"),
        ("empty", StoreError, "cannot load the model"),
        ("mismatched", ManifestError, "no input named 'image'"),
    ],
)
def test_a_broken_model_fails_start_up_clearly(
    scenario: Scenario, tmp_path: Path, mode: str, error: type[Exception], needle: str
) -> None:
    store = _broken_store(scenario, tmp_path, mode)
    with pytest.raises(error) as info:
        create_app(make_settings(store))
    assert needle in str(info.value) and POSE_2D in str(info.value)


@pytest.mark.live
def test_a_corrupt_model_exits_non_zero(scenario: Scenario, tmp_path: Path) -> None:
    store = _broken_store(scenario, tmp_path, "corrupt")
    proc = start_server(store, free_port())
    assert proc.wait(60) != 0
    out = read_log(proc)
    assert b"model.onnx" in out and b"cannot load the model" in out


def _open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc")
async def test_bad_uploads_leak_no_file_handles(client_for: Any, scenario: Scenario) -> None:
    big_garbage = os.urandom(1_500_000)  # past the 1 MiB spool: the upload goes to a temp file
    bad: list[dict[str, Any]] = [
        form(scenario, rgb=big_garbage),
        form(scenario, rgb=big_garbage, camera="{not json"),
        form(scenario, rgb=scenario.rgb_png, depth=big_garbage, pipeline="test-keypoints3d"),
        form(scenario, rgb=big_garbage, colour="red"),
        {"files": {"rgb": ("a.png", big_garbage, "image/png")}},
    ]
    async with client_for(limits={"max_request_bytes": 2_000_000}) as c:
        for kwargs in bad:  # warm-up: lazily opened files (libraries, thread pools) open now
            await c.post("/v1/pose", **kwargs)
        gc.collect()
        before = _open_fds()
        statuses = set()
        for i in range(50):
            kwargs = bad[i % len(bad)]
            statuses.add((await c.post("/v1/pose", **kwargs)).status_code)
        truncated = b'--b\r\nContent-Disposition: form-data; name="rgb"; filename="a"\r\n\r\n'
        for _ in range(5):
            r = await c.post(
                "/v1/pose",
                content=truncated + big_garbage,
                headers={"content-type": "multipart/form-data; boundary=b"},
            )
            statuses.add(r.status_code)
        big = await c.post("/v1/pose", **form(scenario, rgb=os.urandom(2_100_000)))
        statuses.add(big.status_code)
        gc.collect()
        after = _open_fds()
    assert statuses <= {400, 413, 422}, statuses
    assert after <= before + 2, (before, after)  # 55 leaked temp files would show as +55
