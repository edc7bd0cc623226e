"""The Python client: through the real ASGI app, a mock transport, and one live server."""

from __future__ import annotations

import json
from collections.abc import AsyncIterator, Iterator

import cv2
import httpx
import numpy as np
import pytest

from service.api.app import create_app
from service.client import (
    AsyncSextantClient,
    PoseRequestOptions,
    SextantClient,
    SextantHTTPError,
    encode_depth,
    encode_pose_request,
    encode_rgb,
)
from service.io.camera import Camera
from service.pipeline.query import PoseOptions
from service.testing.server import serving
from service.testing.stores import Scenario
from tests.conftest import make_settings


@pytest.fixture
async def aclient(scenario: Scenario) -> AsyncIterator[AsyncSextantClient]:
    app = create_app(make_settings(scenario.store))
    async with app.router.lifespan_context(app):
        await app.state.runtime.wait_ready()
        transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
        async with AsyncSextantClient("http://sextant.test", transport=transport) as c:
            yield c


def _rgb_array(scenario: Scenario) -> np.ndarray:
    bgr = cv2.imdecode(np.frombuffer(scenario.rgb_png, np.uint8), cv2.IMREAD_COLOR)
    return bgr[:, :, ::-1].copy()


def _assert_true_pose(result: object, scenario: Scenario, tol_mm: float = 1.0) -> None:
    poses = result.poses  # type: ignore[attr-defined]
    assert len(poses) == 1
    p = poses[0]
    assert p.R_cam_from_obj.shape == (3, 3) and p.t_cam_from_obj_m.shape == (3,)
    np.testing.assert_allclose(p.R_cam_from_obj, scenario.R_cam_from_obj, atol=1e-2)
    np.testing.assert_allclose(p.t_cam_from_obj_m * 1000, scenario.t_cam_from_obj_mm, atol=tol_mm)


async def test_estimate_returns_typed_frozen_result(
    aclient: AsyncSextantClient, scenario: Scenario
) -> None:
    result = await aclient.estimate(scenario.rgb_png, camera=scenario.camera)
    _assert_true_pose(result, scenario)
    pose = result.poses[0]
    assert pose.object_name == "widget" and pose.cuboid_px.shape == (9, 2)
    with pytest.raises(ValueError):
        pose.R_cam_from_obj[0, 0] = 2.0  # read-only
    with pytest.raises(AttributeError):
        pose.confidence = 0.0  # type: ignore[misc]
    assert result.pipeline.name == "test-keypoints2d"
    assert (result.image_width, result.image_height) == (640, 480)
    assert result.batch.detector >= 1 and all(b >= 1 for b in result.batch.pose)
    assert result.timings_ms.total > 0 and result.timings_ms.preprocess > 0
    assert result.raw["request_id"] == result.request_id
    np.testing.assert_allclose(pose.T_cam_from_obj[:3, 3], pose.t_cam_from_obj_m)


async def test_numpy_inputs_and_camera_object(
    aclient: AsyncSextantClient, scenario: Scenario
) -> None:
    depth_mm = cv2.imdecode(np.frombuffer(scenario.depth_png, np.uint8), cv2.IMREAD_UNCHANGED)
    camera = Camera(
        fx=scenario.camera["fx"],
        fy=scenario.camera["fy"],
        cx=scenario.camera["cx"],
        cy=scenario.camera["cy"],
    )
    for depth in (depth_mm.astype(np.uint16), depth_mm.astype(np.float32) / 1000.0):
        result = await aclient.estimate(
            _rgb_array(scenario), depth, camera=camera, pipeline="test-keypoints3d"
        )
        _assert_true_pose(result, scenario, tol_mm=2.0)


async def test_options_are_sent(aclient: AsyncSextantClient, scenario: Scenario) -> None:
    result = await aclient.estimate(scenario.rgb_png, camera=scenario.camera, objects=["widget"])
    assert len(result.poses) == 1
    result = await aclient.estimate(scenario.rgb_png, camera=scenario.camera, min_confidence=1.0)
    assert result.poses == ()
    result = await aclient.estimate(
        scenario.rgb_png, scenario.depth_png, camera=scenario.camera, refine=True,
        min_confidence=0.1, timeout_ms=5000,
    )  # fmt: skip
    assert result.poses[0].solver.refined


async def test_max_detections_is_sent(aclient: AsyncSextantClient, scenario: Scenario) -> None:
    result = await aclient.estimate(scenario.rgb_png, camera=scenario.camera, max_detections=1)
    assert len(result.poses) == 1
    with pytest.raises(SextantHTTPError) as info:  # over the server's limit (50)
        await aclient.estimate(scenario.rgb_png, camera=scenario.camera, max_detections=51)
    assert info.value.status == 400 and info.value.field == "max_detections"


def test_the_client_sends_every_request_option() -> None:
    assert set(PoseRequestOptions.__annotations__) == set(PoseOptions.model_fields)
    body, _ = encode_pose_request(
        b"\x89PNG\r\n\x1a\n", camera={"fx": 1, "fy": 1, "cx": 0, "cy": 0}, pipeline="p",
        objects=[7], min_confidence=0.5, max_detections=3, refine=False, timeout_ms=900,
    )  # fmt: skip
    sent = {"pipeline": "p", "objects": "7", "min_confidence": "0.5", "max_detections": "3",
            "refine": "none", "timeout_ms": "900"}  # fmt: skip
    for name, value in sent.items():
        assert f'name="{name}"\r\n\r\n{value}\r\n'.encode() in body
    with pytest.raises(TypeError, match="colour"):
        encode_pose_request(b"x", camera={}, colour="red")  # type: ignore[call-arg]


async def test_problem_becomes_typed_error(aclient: AsyncSextantClient, scenario: Scenario) -> None:
    with pytest.raises(SextantHTTPError) as info:
        await aclient.estimate(scenario.rgb_png, camera=scenario.camera, pipeline="nope")
    err = info.value
    assert err.status == 404 and err.field == "pipeline" and "nope" in err.detail
    assert err.problem["type"].endswith("unknown-pipeline")
    with pytest.raises(SextantHTTPError) as info:
        await aclient.estimate(b"not an image", camera=scenario.camera)
    assert info.value.status == 400 and info.value.field == "rgb"


async def test_models_health_ready_render(aclient: AsyncSextantClient, scenario: Scenario) -> None:
    models = await aclient.models()
    assert models["default_pipeline"] == "test-keypoints2d"
    assert await aclient.health() and await aclient.ready()
    png = await aclient.render(scenario.rgb_png, camera=scenario.camera)
    assert cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).shape == (480, 640, 3)


def test_retry_after_and_non_json_errors() -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        if request.url.path == "/readyz":
            return httpx.Response(503, json={"status": "warming up"}, headers={"Retry-After": "2"})
        if request.url.path == "/v1/models":
            return httpx.Response(502, text="bad gateway")
        assert request.headers["authorization"] == "Bearer k"
        assert request.headers["content-type"].startswith("multipart/form-data; boundary=")
        return httpx.Response(
            503,
            json={"type": "/problems/overloaded", "title": "Service overloaded", "status": 503,
                  "detail": "queue full"},
            headers={"Retry-After": "1"},
        )  # fmt: skip

    with SextantClient("http://x", api_key="k", transport=httpx.MockTransport(handler)) as c:
        assert c.ready() is False
        with pytest.raises(SextantHTTPError) as info:
            c.estimate(b"\x89PNG\r\n\x1a\n", camera={"fx": 1, "fy": 1, "cx": 0, "cy": 0})
        assert info.value.status == 503 and info.value.retry_after_s == 1.0
        assert info.value.title == "Service overloaded"
        with pytest.raises(SextantHTTPError) as info:
            c.models()
        assert info.value.status == 502 and "bad gateway" in info.value.detail


def test_encoders_validate_and_round_trip() -> None:
    rgb = np.zeros((4, 5, 3), np.uint8)
    rgb[..., 0] = 200  # red
    name, data, mime = encode_rgb(rgb)
    back = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    assert mime == "image/png" and back[0, 0].tolist() == [0, 0, 200]  # BGR on disk
    with pytest.raises(ValueError):
        encode_rgb(np.zeros((4, 5), np.uint8))
    with pytest.raises(ValueError):
        encode_depth(np.zeros((4, 5), np.int32))
    _, npy, _ = encode_depth(np.ones((4, 5), np.float64))
    assert npy.startswith(b"\x93NUMPY")
    body, ctype = encode_pose_request(
        rgb, camera={"fx": 1.0, "fy": 1.0, "cx": 2, "cy": 2}, objects=["1", 2], refine="icp"
    )
    boundary = ctype.split("boundary=")[1]
    assert body.endswith(f"--{boundary}--\r\n".encode())
    assert b'name="objects"\r\n\r\n1,2\r\n' in body and b"icp" in body
    assert json.dumps({"fx": 1.0, "fy": 1.0, "cx": 2, "cy": 2}).encode() in body


@pytest.fixture(scope="module")
def live_url(scenario: Scenario) -> Iterator[str]:
    with serving(scenario.store) as url:
        yield url


@pytest.mark.live
def test_sync_client_against_a_live_server(live_url: str, scenario: Scenario) -> None:
    with SextantClient(live_url) as c:
        assert c.ready()
        result = c.estimate(scenario.rgb_png, camera=scenario.camera)
        _assert_true_pose(result, scenario)
        assert c.models()["pipelines"]
