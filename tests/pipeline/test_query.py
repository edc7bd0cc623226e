"""The one bytes -> PoseQuery builder: its limit checks and its decode, without HTTP."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np
import pytest

from service.errors import (
    CameraError,
    DepthError,
    ImageDecodeError,
    InputError,
    SextantError,
    ValidationFailed,
)
from service.pipeline.query import PoseOptions, build_query, check_options, parse_options
from service.runtime import Runtime
from service.settings import LimitSettings
from service.testing.stores import K, Scenario
from tests.conftest import make_settings

LIMITS = LimitSettings(max_detections=5, default_timeout_ms=2000, max_timeout_ms=3000)


@pytest.fixture(scope="module")
def runtime(scenario: Scenario) -> Runtime:
    return Runtime(make_settings(scenario.store, batching={"warmup": False}))


def _raises(
    exc: type[SextantError], field: str, fn: Callable[..., Any], *args: Any, **kwargs: Any
) -> SextantError:
    """Call ``fn``; it must raise ``exc`` naming ``field``."""
    with pytest.raises(exc) as info:
        fn(*args, **kwargs)
    assert info.value.field == field, info.value.detail
    return info.value


def test_defaults_come_from_the_limits(runtime: Runtime, scenario: Scenario) -> None:
    built = build_query(
        scenario.rgb_png,
        None,
        scenario.camera,
        PoseOptions(),
        limits=LIMITS,
        pipeline=runtime.pipeline("test-keypoints2d"),
        arrived=(arrived := time.monotonic()),
    )
    q = built.query
    assert q.deadline == pytest.approx(arrived + 2.0)
    assert q.max_detections == 5 and q.objects is None and q.refine == "none"
    assert q.min_confidence == 0.0 and q.depth_mm is None
    assert q.rgb.shape == (480, 640, 3) and q.rgb.dtype == np.uint8
    np.testing.assert_allclose(q.K, K)
    assert built.decode_ms > 0.0


def test_options_reach_the_query(runtime: Runtime, scenario: Scenario) -> None:
    opts = PoseOptions(
        objects=["widget", 7], min_confidence=0.25, max_detections=2, refine="icp", timeout_ms=3000
    )
    q = build_query(
        scenario.rgb_png,
        scenario.depth_png,
        scenario.camera,
        opts,
        limits=LIMITS,
        pipeline=runtime.pipeline("test-keypoints3d"),
        arrived=(arrived := time.monotonic()),
    ).query
    assert q.objects == frozenset({7}) and q.max_detections == 2 and q.refine == "icp"
    assert q.min_confidence == 0.25 and q.deadline == pytest.approx(arrived + 3.0)
    assert q.depth_mm is not None and q.depth_mm.shape == (480, 640)
    depth = cv2.imdecode(np.frombuffer(scenario.depth_png, np.uint8), cv2.IMREAD_UNCHANGED)
    np.testing.assert_allclose(q.depth_mm, depth.astype(np.float32))  # depth_scale 1 mm/unit


@pytest.mark.parametrize(
    "options,field,message",
    [
        ({"timeout_ms": 3001}, "timeout_ms", "timeout_ms 3001 is over the limit of 3000"),
        ({"max_detections": 6}, "max_detections", "max_detections 6 is over the limit of 5"),
        ({"objects": ["gizmo"]}, "objects", "unknown object(s) gizmo"),
        ({"refine": "icp"}, "depth", "refine=icp needs a depth image"),
    ],
)
def test_limits_are_checked(
    runtime: Runtime, options: dict[str, Any], field: str, message: str
) -> None:
    err = _raises(
        InputError,
        field,
        check_options,
        PoseOptions(**options),
        LIMITS,
        runtime.pipeline("test-keypoints2d"),
        has_depth=False,
    )
    assert message in err.detail


def test_a_depth_pipeline_needs_depth(runtime: Runtime) -> None:
    err = _raises(
        DepthError,
        "depth",
        check_options,
        PoseOptions(),
        LIMITS,
        runtime.pipeline("test-keypoints3d"),
        has_depth=False,
    )
    assert "needs a depth image" in err.detail
    check_options(PoseOptions(), LIMITS, runtime.pipeline("test-keypoints3d"), has_depth=True)


def test_refine_is_validated(runtime: Runtime) -> None:
    _raises(ValidationFailed, "refine", parse_options, {"refine": "magic"})
    unchecked = PoseOptions.model_construct(refine="magic")  # type: ignore[arg-type]
    _raises(
        InputError,
        "refine",
        check_options,
        unchecked,
        LIMITS,
        runtime.pipeline("test-keypoints2d"),
        has_depth=True,
    )


def test_an_unset_refine_takes_the_pipelines_default_when_there_is_depth(
    runtime: Runtime, monkeypatch: pytest.MonkeyPatch
) -> None:
    p = runtime.pipeline("test-keypoints2d")
    assert p.manifest.refine == "none"
    assert check_options(PoseOptions(), LIMITS, p, has_depth=True).refine == "none"
    monkeypatch.setattr(p, "manifest", p.manifest.model_copy(update={"refine": "icp"}))
    assert check_options(PoseOptions(), LIMITS, p, has_depth=True).refine == "icp"
    # the default needs depth to refine on: an RGB-only request is not refused, just not refined
    assert check_options(PoseOptions(), LIMITS, p, has_depth=False).refine == "none"
    said = parse_options({"refine": "none"})
    assert check_options(said, LIMITS, p, has_depth=True).refine == "none"


def test_options_are_checked_before_any_image_is_decoded(runtime: Runtime) -> None:
    _raises(
        InputError,
        "timeout_ms",
        build_query,
        b"not an image",
        None,
        {},
        PoseOptions(timeout_ms=99_999),
        limits=LIMITS,
        pipeline=runtime.pipeline("test-keypoints2d"),
        arrived=0.0,
    )


def test_images_and_camera_are_checked(runtime: Runtime, scenario: Scenario) -> None:
    kw = {
        "limits": LIMITS,
        "pipeline": runtime.pipeline("test-keypoints2d"),
        "arrived": time.monotonic(),
    }
    _raises(
        ImageDecodeError, "rgb", build_query, b"junk", None, scenario.camera, PoseOptions(), **kw
    )
    wrong = {**scenario.camera, "width": 320}
    _raises(
        CameraError, "camera.width", build_query, scenario.rgb_png, None, wrong, PoseOptions(), **kw
    )
    small = cv2.imencode(".png", np.full((240, 320), 600, np.uint16))[1].tobytes()
    _raises(
        DepthError,
        "depth",
        build_query,
        scenario.rgb_png,
        small,
        scenario.camera,
        PoseOptions(),
        **kw,
    )
