"""The in-process pipeline (used by eval and the benchmarks): the fixture's known pose, and the
same query as an HTTP request for the same bytes."""

from __future__ import annotations

import asyncio
import gc
import json
import time
import weakref
from collections.abc import Iterator

import numpy as np
import pytest

from service.api.app import create_app
from service.errors import InputError
from service.eval.estimators import inprocess_estimator
from service.inprocess import InProcessPipeline
from service.pipeline.runner import PipelineResult, PosePipeline, PoseQuery
from service.testing.stores import Scenario
from tests.conftest import make_settings, running_client


@pytest.fixture(scope="module")
def inprocess(scenario: Scenario) -> Iterator[InProcessPipeline]:
    p = InProcessPipeline(scenario.store, "test-keypoints3d", onnx={"intra_op_threads": 1})
    yield p
    p.close()


def test_inprocess_estimator_returns_the_encoded_pose(scenario: Scenario) -> None:
    est = inprocess_estimator(scenario.store, "test-keypoints3d")
    out = est(scenario.rgb_png, scenario.depth_png, scenario.camera)
    assert len(out) == 1 and out[0].obj_id == 7
    np.testing.assert_allclose(out[0].t_cam_from_obj_mm, scenario.t_cam_from_obj_mm, atol=1.0)
    assert {"detect", "pose", "solve", "decode", "preprocess"} <= set(out[0].timings_ms)


def test_inprocess_pipeline_closes_cleanly(scenario: Scenario) -> None:
    p = InProcessPipeline(scenario.store, None, onnx={"intra_op_threads": 1})
    result, decode_ms = p.estimate_bytes(scenario.rgb_png, None, scenario.camera)
    assert len(result.poses) == 1 and decode_ms > 0
    p.close()


def test_a_closed_pipeline_is_freed(scenario: Scenario) -> None:
    """Its models go with it: an evaluation of seven pipelines in turn used to keep all seven
    runtimes (the exit hook held them) and grew past 12 GB."""
    p = InProcessPipeline(scenario.store, None, onnx={"intra_op_threads": 1})
    ref = weakref.ref(p)
    p.close()
    del p
    gc.collect()
    assert ref() is None


def test_inprocess_checks_the_http_limits(inprocess: InProcessPipeline, scenario: Scenario) -> None:
    limit = inprocess.settings.limits.max_timeout_ms
    with pytest.raises(InputError) as info:
        inprocess.estimate_bytes(
            scenario.rgb_png, scenario.depth_png, scenario.camera, timeout_ms=limit + 1
        )
    assert info.value.field == "timeout_ms"
    with pytest.raises(InputError) as info:
        inprocess.estimate_bytes(scenario.rgb_png, None, scenario.camera)
    assert info.value.field == "depth"  # the pipeline needs depth


async def test_http_and_inprocess_build_the_same_query(
    inprocess: InProcessPipeline, scenario: Scenario, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[tuple[PoseQuery, float]] = []
    estimate = PosePipeline.estimate

    async def recording(self: PosePipeline, q: PoseQuery) -> PipelineResult:
        seen.append((q, time.monotonic()))
        return await estimate(self, q)

    monkeypatch.setattr(PosePipeline, "estimate", recording)
    options = {"objects": ["widget"], "min_confidence": 0.1, "max_detections": 3}
    options |= {"refine": "icp", "timeout_ms": 5000}
    app = create_app(make_settings(scenario.store))
    async with running_client(app) as c:
        files = {"rgb": ("a.png", scenario.rgb_png, "image/png"),
                 "depth": ("d.png", scenario.depth_png, "image/png")}  # fmt: skip
        fields = {k: ",".join(v) if isinstance(v, list) else str(v) for k, v in options.items()}
        fields |= {"camera": json.dumps(scenario.camera), "pipeline": "test-keypoints3d"}
        r = await c.post("/v1/pose", files=files, data=fields)
        assert r.status_code == 200, r.text
    await asyncio.to_thread(
        inprocess.estimate_bytes,
        scenario.rgb_png,
        scenario.depth_png,
        scenario.camera,
        **options,  # type: ignore[arg-type]
    )
    (http_q, http_at), (local_q, local_at) = seen
    for name in ("rgb", "K", "depth_mm"):
        np.testing.assert_array_equal(getattr(http_q, name), getattr(local_q, name), name)
    for name in ("objects", "min_confidence", "max_detections", "refine"):
        assert getattr(http_q, name) == getattr(local_q, name), name
    assert local_q.objects == frozenset({7}) and local_q.refine == "icp"
    # both deadlines are 5 s after arrival; arrival is a moment before the pipeline is called
    for q, at in ((http_q, http_at), (local_q, local_at)):
        assert 0.0 < at + 5.0 - q.deadline < 1.0
