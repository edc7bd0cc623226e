"""Every listed error is a problem+json response with the right status; bad input is never 500."""

from __future__ import annotations

import asyncio
import base64
import json
import threading
import time
from collections.abc import Mapping

import cv2
import httpx
import numpy as np
import pytest

from service.api.app import create_app
from service.store.loader import onnx_session_factory
from service.testing.stores import Scenario
from tests.conftest import make_settings, running_client


def form(
    s: Scenario,
    *,
    rgb: bytes | None = None,
    camera: object = None,
    depth: bytes | None = None,
    **fields: str,
) -> dict:
    files = {"rgb": ("rgb.png", s.rgb_png if rgb is None else rgb, "image/png")}
    if depth is not None:
        files["depth"] = ("depth.png", depth, "image/png")
    cam = s.camera if camera is None else camera
    return {
        "files": files,
        "data": {"camera": cam if isinstance(cam, str) else json.dumps(cam), **fields},
    }


def json_body(s: Scenario, **fields: object) -> dict:
    """The ``application/json`` body of the scene: the image in base64, the camera, ``fields``."""
    return {"rgb_base64": base64.b64encode(s.rgb_png).decode(), "camera": s.camera, **fields}


def assert_problem(r: httpx.Response, status: int, field: str | None = None) -> dict:
    assert r.status_code == status, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    body = r.json()
    assert {"type", "title", "status", "detail"} <= set(body)
    assert body["status"] == status
    if field is not None:
        assert body.get("field") == field, body
    return body


async def test_unreadable_image_is_400(client: httpx.AsyncClient, scenario: Scenario) -> None:
    r = await client.post("/v1/pose", **form(scenario, rgb=b"this is text, not a PNG"))
    assert_problem(r, 400, "rgb")


async def test_truncated_png_is_400(client: httpx.AsyncClient, scenario: Scenario) -> None:
    r = await client.post("/v1/pose", **form(scenario, rgb=scenario.rgb_png[:200]))
    assert_problem(r, 400, "rgb")


@pytest.mark.parametrize(
    "camera,field",
    [
        ({"fx": -1, "fy": 500, "cx": 320, "cy": 240}, "camera.fx"),
        ({"fx": 500, "fy": 500, "cx": 9000, "cy": 240}, "camera.cx"),
        ({"fx": 500, "fy": 500, "cx": 320}, "camera"),
        ("{not json", "camera"),
    ],
)
async def test_bad_camera_is_400(
    client: httpx.AsyncClient, scenario: Scenario, camera: object, field: str
) -> None:
    r = await client.post("/v1/pose", **form(scenario, camera=camera))
    assert_problem(r, 400, field)


async def test_missing_camera_is_400(client: httpx.AsyncClient, scenario: Scenario) -> None:
    r = await client.post("/v1/pose", files={"rgb": ("a.png", scenario.rgb_png, "image/png")})
    assert_problem(r, 400, "camera")


async def test_depth_of_another_size_is_400(client: httpx.AsyncClient, scenario: Scenario) -> None:
    small = cv2.imencode(".png", np.full((240, 320), 600, np.uint16))[1].tobytes()
    r = await client.post("/v1/pose", **form(scenario, depth=small, pipeline="test-keypoints3d"))
    assert_problem(r, 400, "depth")


async def test_jpeg_sent_as_depth_is_400(client: httpx.AsyncClient, scenario: Scenario) -> None:
    jpeg = cv2.imencode(".jpg", np.zeros((480, 640, 3), np.uint8))[1].tobytes()
    r = await client.post("/v1/pose", **form(scenario, depth=jpeg, pipeline="test-keypoints3d"))
    assert_problem(r, 400, "depth")


async def test_rgbd_pipeline_without_depth_is_400(
    client: httpx.AsyncClient, scenario: Scenario
) -> None:
    r = await client.post("/v1/pose", **form(scenario, pipeline="test-keypoints3d"))
    assert_problem(r, 400, "depth")


async def test_icp_without_depth_is_400(client: httpx.AsyncClient, scenario: Scenario) -> None:
    r = await client.post("/v1/pose", **form(scenario, refine="icp"))
    assert_problem(r, 400, "depth")


async def test_unknown_pipeline_is_404(client: httpx.AsyncClient, scenario: Scenario) -> None:
    r = await client.post("/v1/pose", **form(scenario, pipeline="nope"))
    body = assert_problem(r, 404, "pipeline")
    assert "test-keypoints2d" in body["detail"]


async def test_too_large_body_is_413(client_for, scenario: Scenario) -> None:
    async with client_for(limits={"max_request_bytes": 4096}) as c:
        r = await c.post("/v1/pose", **form(scenario))
        assert_problem(r, 413)


async def test_too_many_pixels_is_413(client_for, scenario: Scenario) -> None:
    async with client_for(limits={"max_pixels": 1000}) as c:
        r = await c.post("/v1/pose", **form(scenario))
        assert_problem(r, 413, "rgb")


async def test_unsupported_media_type_is_415(client: httpx.AsyncClient) -> None:
    r = await client.post("/v1/pose", content=b"x", headers={"content-type": "text/plain"})
    assert_problem(r, 415)


@pytest.mark.parametrize(
    "fields,field",
    [
        ({"min_confidence": "2"}, "min_confidence"),
        ({"refine": "magic"}, "refine"),
        ({"max_detections": "0"}, "max_detections"),
        ({"timeout_ms": "abc"}, "timeout_ms"),
        ({"colour": "red"}, "colour"),
    ],
)
async def test_invalid_options(
    client: httpx.AsyncClient, scenario: Scenario, fields: Mapping[str, str], field: str
) -> None:
    r = await client.post("/v1/pose", **form(scenario, **fields))
    assert_problem(r, 422, field)


@pytest.mark.parametrize(
    "fields,field",
    [({"timeout_ms": "60001"}, "timeout_ms"), ({"max_detections": "51"}, "max_detections")],
)
async def test_options_over_the_limits_are_400(
    client: httpx.AsyncClient, scenario: Scenario, fields: Mapping[str, str], field: str
) -> None:
    r = await client.post("/v1/pose", **form(scenario, **fields))
    assert "over the limit" in assert_problem(r, 400, field)["detail"]


async def test_json_validation_errors(client: httpx.AsyncClient, scenario: Scenario) -> None:
    r = await client.post("/v1/pose", json={"camera": scenario.camera})
    assert_problem(r, 400, "rgb_url")
    r = await client.post("/v1/pose", content=b"{", headers={"content-type": "application/json"})
    assert_problem(r, 400, "body")
    r = await client.post("/v1/pose", json={"rgb_base64": "!!!", "camera": scenario.camera})
    assert_problem(r, 400, "rgb_base64")


async def test_url_to_loopback_is_refused(client: httpx.AsyncClient, scenario: Scenario) -> None:
    r = await client.post(
        "/v1/pose", json={"rgb_url": "http://127.0.0.1:9/x.png", "camera": scenario.camera}
    )
    assert_problem(r, 400, "rgb_url")


async def test_unknown_route_is_a_problem(client: httpx.AsyncClient) -> None:
    assert_problem(await client.get("/v9/nothing"), 404)  # /v2 is the inference protocol
    assert_problem(await client.get("/v1/models/nope"), 404)


class SlowSession:
    """Wraps a real session and sleeps first: lets tests fill queues and pass deadlines."""

    def __init__(self, inner, delay_s: float, gate: threading.Event | None = None) -> None:
        self.inner, self.delay_s, self.gate = inner, delay_s, gate
        self.inputs, self.outputs = inner.inputs, inner.outputs

    def run(self, feeds):
        if self.gate is not None:
            self.gate.wait(5)
        time.sleep(self.delay_s)
        return self.inner.run(feeds)


def slow_factory(delay_s: float, gate: threading.Event | None = None):
    real = onnx_session_factory(1, 1)
    return lambda path: SlowSession(real(path), delay_s, gate)


async def test_deadline_is_504(scenario: Scenario) -> None:
    app = create_app(
        make_settings(scenario.store, batching={"warmup": False}), session_factory=slow_factory(0.3)
    )
    async with running_client(app) as c:
        r = await c.post("/v1/pose", **form(scenario, timeout_ms="100"))
        assert_problem(r, 504)


async def test_full_queue_is_503_with_retry_after(scenario: Scenario) -> None:
    gate = threading.Event()
    app = create_app(
        make_settings(
            scenario.store,
            batching={"warmup": False, "queue_size": 1, "max_batch_size": 1},
            limits={"max_detections": 1},  # a queue of 1 crop holds any one request
        ),
        session_factory=slow_factory(0.0, gate),
    )
    async with running_client(app) as c:
        tasks = [asyncio.ensure_future(c.post("/v1/pose", **form(scenario))) for _ in range(4)]
        await asyncio.sleep(0.5)
        gate.set()
        rs = await asyncio.gather(*tasks)
    statuses = sorted(r.status_code for r in rs)
    assert 503 in statuses and 200 in statuses
    r503 = next(r for r in rs if r.status_code == 503)
    assert_problem(r503, 503)
    assert int(r503.headers["retry-after"]) >= 1


class BrokenSession:
    def __init__(self, inner, mode: str) -> None:
        self.inner, self.mode = inner, mode
        self.inputs, self.outputs = inner.inputs, inner.outputs

    def run(self, feeds):
        out = self.inner.run(feeds)
        if self.mode == "raise":
            raise RuntimeError("the GPU fell off")
        return {k: v[..., :1] for k, v in out.items()}  # wrong shapes


@pytest.mark.parametrize("mode", ["raise", "shape"])
async def test_a_failing_pose_model_is_500_and_the_service_recovers(
    scenario: Scenario, mode: str
) -> None:
    real = onnx_session_factory(1, 1)
    broken = {"on": True}

    def factory(path):
        s = real(path)
        if "pose-keypoints2d" in str(path):
            b = BrokenSession(s, mode)
            orig = b.run
            b.run = lambda feeds: orig(feeds) if broken["on"] else s.run(feeds)  # type: ignore
            return b
        return s

    app = create_app(
        make_settings(scenario.store, batching={"warmup": False}), session_factory=factory
    )
    async with running_client(app) as c:
        r = await c.post("/v1/pose", **form(scenario))
        assert_problem(r, 500)
        broken["on"] = False
        r = await c.post("/v1/pose", **form(scenario))
        assert r.status_code == 200


async def test_a_streamed_body_over_the_cap_is_413(client_for, scenario: Scenario) -> None:
    async def chunks():
        for _ in range(64):
            yield b"x" * 1024

    async with client_for(limits={"max_request_bytes": 8192}) as c:
        r = await c.post("/v1/pose", content=chunks(), headers={"content-type": "application/json"})
        assert_problem(r, 413, "body")


async def test_an_unexpected_bug_is_a_500_problem_with_the_request_id(
    scenario: Scenario,
) -> None:
    app = create_app(make_settings(scenario.store))

    def broken_solve(*args, **kwargs):
        raise RuntimeError("a bug")

    app.state.runtime.pipelines["test-keypoints2d"].solve_all = broken_solve
    async with running_client(app) as c:
        r = await c.post("/v1/pose", **form(scenario), headers={"X-Request-ID": "req-42"})
    body = assert_problem(r, 500)
    assert r.headers["x-request-id"] == "req-42" and "a bug" not in body["detail"]


@pytest.mark.parametrize("shape", [(2, 4000), (4000, 2)])
async def test_extreme_aspect_ratios_are_not_500(
    client: httpx.AsyncClient, scenario: Scenario, shape: tuple[int, int]
) -> None:
    png = cv2.imencode(".png", np.zeros((*shape, 3), np.uint8))[1].tobytes()
    camera = {"fx": 500.0, "fy": 500.0, "cx": shape[1] / 2, "cy": shape[0] / 2}
    r = await client.post("/v1/pose", **form(scenario, rgb=png, camera=camera))
    assert r.status_code == 200, r.text


async def test_json_objects_take_ids_and_names(
    client: httpx.AsyncClient, scenario: Scenario
) -> None:
    for objects in ([7], ["widget"], [7, "widget"]):
        r = await client.post("/v1/pose", json=json_body(scenario, objects=objects))
        assert r.status_code == 200 and len(r.json()["poses"]) == 1, r.text
