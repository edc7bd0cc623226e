"""One deadline per request, from arrival to response: ``timeout_ms`` bounds the URL fetch (not
the fetch settings' own 20 s), the decode, the model queues and the solvers."""

from __future__ import annotations

import asyncio
import time

import httpx
import numpy as np
import pytest

from service.api.app import create_app
from service.errors import DeadlineExceeded
from service.io.fetch import UrlFetcher
from service.pipeline.query import PoseOptions, build_query
from service.settings import LimitSettings
from service.testing.stores import Scenario
from tests.api.test_errors import assert_problem
from tests.conftest import make_settings, running_client


async def test_timeout_ms_bounds_a_url_fetch(scenario: Scenario) -> None:
    async def hang(request: httpx.Request) -> httpx.Response:
        await asyncio.sleep(30)
        raise AssertionError("never answered")

    fetcher = UrlFetcher(
        resolver=lambda host: ["93.184.215.14"],
        transport=httpx.MockTransport(hang),
        read_timeout_s=20,
        total_timeout_s=20,
    )
    app = create_app(make_settings(scenario.store, batching={"warmup": False}), fetcher=fetcher)
    async with running_client(app) as c:
        body = {
            "rgb_url": "http://images.example.com/x.png",
            "camera": scenario.camera,
            "timeout_ms": 400,
        }
        t0 = time.monotonic()
        r = await c.post("/v1/pose", json=body)
        took = time.monotonic() - t0
    assert_problem(r, 504, "rgb_url")
    assert 0.35 < took < 2.0, took


def test_a_request_that_expired_before_decoding_is_not_decoded(scenario: Scenario) -> None:
    from service.runtime import Runtime

    rt = Runtime(make_settings(scenario.store, batching={"warmup": False}))
    limits = LimitSettings()
    with pytest.raises(DeadlineExceeded, match="before decoding"):
        build_query(
            b"not even an image: it would be a 400 if it were decoded",
            None,
            scenario.camera,
            PoseOptions(timeout_ms=50),
            limits=limits,
            pipeline=rt.pipeline(None),
            arrived=time.monotonic() - 1.0,
        )


def test_the_solvers_stop_at_the_deadline(scenario: Scenario) -> None:
    from service.runtime import Runtime

    rt = Runtime(make_settings(scenario.store, batching={"warmup": False}))
    pipeline = rt.pipeline("test-keypoints2d")
    built = build_query(
        scenario.rgb_png,
        None,
        scenario.camera,
        PoseOptions(),
        limits=LimitSettings(),
        pipeline=pipeline,
        arrived=time.monotonic(),
    )
    q = built.query
    dets = pipeline.detector_worker.run_now([pipeline.detector_job(q.rgb)])[0]
    crops = pipeline.crops(q, dets)
    outputs = pipeline.pose_worker.run_now([c.job for c in crops])
    assert len(crops) == 1
    poses, _, _ = pipeline.solve_all(crops, outputs, q)
    assert len(poses) == 1 and np.all(np.isfinite(poses[0].t_cam_from_obj_m))
    late = type(q)(**{**q.__dict__, "deadline": time.monotonic() - 0.001})
    with pytest.raises(DeadlineExceeded, match="solving"):
        pipeline.solve_all(crops, outputs, late)
    with pytest.raises(DeadlineExceeded, match="cropping"):
        pipeline.crops(late, dets)
