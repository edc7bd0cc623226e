"""The optional ``points_uv`` input: each depth point's pixel in the crop reaches the model, in the
order of ``points``, and models without it cost nothing more."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from service.api.app import create_app
from service.errors import InferenceError
from service.geometry.backproject import sample_indices
from service.pipeline import runner
from service.pipeline.models import PoseBatch, PoseJob
from service.store.loader import load_model, onnx_session_factory
from service.testing.stores import (
    CROP,
    NUM_POINTS,
    PADDING,
    UV_BASE_CONFIDENCE,
    UV_WEIGHTS,
    K,
    Scenario,
    object_depth_png,
    write_densepose_uv,
)
from tests.conftest import make_settings, running_client

FACTORY = onnx_session_factory(1, 1)


class RecordingSession:
    """Wraps a real session and keeps the feeds of every call."""

    def __init__(self, inner: Any, calls: list[dict[str, np.ndarray]]) -> None:
        self.inner, self.calls = inner, calls
        self.inputs, self.outputs = inner.inputs, inner.outputs

    def run(self, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        self.calls.append({n: np.array(a) for n, a in feeds.items()})
        return self.inner.run(feeds)


@pytest.fixture(scope="module")
def uv_store(scenario: Scenario, tmp_path_factory: pytest.TempPathFactory) -> Path:
    store = tmp_path_factory.mktemp("uv") / "store"
    shutil.copytree(scenario.store, store)
    assert write_densepose_uv(store) == "test-densepose-uv"
    return store


def _expected(depth_mm: np.ndarray, box: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """(points, points_uv) for the box, from the contract alone: valid pixels of the box in
    row-major order, sampled with seed 0, back-projected and centred; their pixels in the crop."""
    x0, y0 = int(np.floor(box[0])), int(np.floor(box[1]))
    x1, y1 = int(np.ceil(box[2])), int(np.ceil(box[3]))
    rows, cols = np.nonzero(depth_mm[y0:y1, x0:x1] > 0)
    idx = sample_indices(len(rows), NUM_POINTS, seed=0)
    u, v = (cols[idx] + x0).astype(np.float64), (rows[idx] + y0).astype(np.float64)
    z = depth_mm[v.astype(int), u.astype(int)] / 1000.0
    pts = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
    side = PADDING * max(box[2] - box[0], box[3] - box[1])
    wx0 = 0.5 * (box[0] + box[2]) - 0.5 * side
    wy0 = 0.5 * (box[1] + box[3]) - 0.5 * side
    uv = np.stack([(u - wx0) * CROP / side, (v - wy0) * CROP / side], axis=1)
    return pts - pts.mean(axis=0), uv


async def _pose(
    store: Path, scenario: Scenario, pipeline: str, depth_png: bytes
) -> tuple[dict[str, Any], list[dict[str, np.ndarray]]]:
    """The one pose of the caller's box, and the feeds of the pipeline's pose model."""
    calls: list[dict[str, np.ndarray]] = []
    model = json.loads((store / f"pipelines/{pipeline}.json").read_text())["pose_model"]

    def factory(path: Path) -> Any:
        s = FACTORY(path)
        return RecordingSession(s, calls) if path.parent.parent.name == model else s

    box = {"bbox_xyxy": scenario.box_xyxy.tolist(), "object": 7}
    settings = make_settings(store, batching={"warmup": False})
    async with running_client(create_app(settings, session_factory=factory)) as c:
        r = await c.post(
            "/v1/pose",
            files={
                "rgb": ("rgb.png", scenario.rgb_png, "image/png"),
                "depth": ("depth.png", depth_png, "image/png"),
            },
            data={
                "camera": json.dumps(scenario.camera),
                "pipeline": pipeline,
                "boxes": json.dumps([box]),
            },
        )
    assert r.status_code == 200, r.text
    (pose,) = r.json()["poses"]
    return pose, calls


async def test_the_model_gets_each_points_crop_pixel(uv_store: Path, scenario: Scenario) -> None:
    depth_png = object_depth_png()  # the object's surface: holes in the box, a real sampling
    pose, calls = await _pose(uv_store, scenario, "test-densepose-uv", depth_png)
    (feeds,) = calls
    assert set(feeds) == {"image", "points", "points_uv"}
    assert feeds["points_uv"].dtype == np.float32
    assert feeds["points_uv"].shape == (1, NUM_POINTS, 2)
    depth_mm = cv2.imdecode(np.frombuffer(depth_png, np.uint8), cv2.IMREAD_UNCHANGED)
    pts, uv = _expected(depth_mm.astype(np.float64), scenario.box_xyxy.tolist())
    np.testing.assert_allclose(feeds["points_uv"][0], uv, rtol=0, atol=1e-4)
    np.testing.assert_allclose(feeds["points"][0], pts, rtol=0, atol=1e-6)  # same rows
    assert np.all(uv > -1.0) and np.all(uv < CROP)  # inside the crop (the box is padded)
    # the graph's confidence is a function of points_uv: what it got shows in the pose
    best = UV_BASE_CONFIDENCE + uv @ np.array(UV_WEIGHTS)
    assert pose["confidence"] == pytest.approx(float(best.max()), abs=1e-5)
    assert pose["detection_score"] == 1.0


async def test_models_without_points_uv_get_no_pixels(
    uv_store: Path, scenario: Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_pixels(*args: Any, **kwargs: Any) -> Any:
        raise AssertionError("pixels computed for a model without points_uv")

    monkeypatch.setattr(runner, "backproject_depth_with_pixels", no_pixels)
    _, calls = await _pose(uv_store, scenario, "test-densepose", scenario.depth_png)
    (feeds,) = calls
    assert set(feeds) == {"image", "points"}


def test_pose_batch_warms_up_with_zeros_and_needs_points_uv(uv_store: Path) -> None:
    batch = PoseBatch(load_model(uv_store / "models/pose-densepose-uv", FACTORY))
    job = batch.warmup_job()
    assert job.points_uv is not None and job.points is not None
    assert job.points_uv.shape == (NUM_POINTS, 2) and not job.points_uv.any()
    (out,) = batch([job])
    assert not isinstance(out, Exception)
    np.testing.assert_allclose(out["confidence"], UV_BASE_CONFIDENCE, atol=1e-7)
    with pytest.raises(InferenceError, match="points_uv"):
        batch([PoseJob(image=job.image, points=job.points, class_row=0)])
    plain = PoseBatch(load_model(uv_store / "models/pose-densepose", FACTORY))
    assert plain.warmup_job().points_uv is None
