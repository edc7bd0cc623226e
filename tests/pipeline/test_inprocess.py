"""The in-process pipeline (used by eval and the benchmarks) returns the fixture's known pose."""

from __future__ import annotations

import numpy as np

from service.pipeline.inprocess import InProcessPipeline, build_estimator
from tests.support.stores import Scenario


def test_inprocess_estimator_returns_the_encoded_pose(scenario: Scenario) -> None:
    est = build_estimator(scenario.store, "test-keypoints3d")
    out = est(scenario.rgb_png, scenario.depth_png, scenario.camera)
    assert len(out) == 1 and out[0].obj_id == 7
    np.testing.assert_allclose(out[0].t_cam_from_obj_mm, scenario.t_cam_from_obj_mm, atol=1.0)
    assert {"detect", "pose", "solve", "decode"} <= set(out[0].timings_ms)


def test_inprocess_pipeline_closes_cleanly(scenario: Scenario) -> None:
    p = InProcessPipeline(scenario.store, None, onnx={"intra_op_threads": 1})
    result, decode_ms = p.estimate_bytes(scenario.rgb_png, None, scenario.camera)
    assert len(result.poses) == 1 and decode_ms > 0
    p.close()
