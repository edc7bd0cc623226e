"""Tests of service.eval.runner with a fake estimator that returns the true poses."""

from __future__ import annotations

import io
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from service.errors import GeometryError, ShapeError
from service.eval.bop_io import Target, read_results_csv
from service.eval.runner import Estimate, RunTimings, as_estimate, run_eval, speed_summary
from tests.eval.synthetic_bop import GTS


def oracle(calls: list[dict]):
    """An estimator that decodes the image to find which one it is and returns its gt poses."""

    def estimate(rgb: bytes, depth: bytes | None, camera: dict[str, float]) -> list[Estimate]:
        img = cv2.imdecode(np.frombuffer(rgb, np.uint8), cv2.IMREAD_COLOR)
        im_id = (int(img[0, 0, 0]) - 90) // 10  # the helper paints image im_id with 90 + 10 im
        assert depth is not None
        calls.append({"im_id": im_id, "camera": camera})
        timings = {"detect": 2.0, "pose": 3.0, "total": 6.0}
        return [Estimate(g.obj_id, 0.9, g.R, g.t, timings) for g in GTS if g.im_id == im_id]

    return estimate


def test_run_eval_writes_results_and_timings(dataset: Path, tmp_path: Path) -> None:
    calls: list[dict] = []
    stream = io.StringIO()
    timings = RunTimings()
    rows = run_eval(
        dataset, estimator=oracle(calls), out_dir=tmp_path, progress=stream, timings=timings
    )
    assert [c["im_id"] for c in calls] == [0, 1, 3]
    assert calls[0]["camera"] == {
        "fx": 200.0,
        "fy": 200.0,
        "cx": 64.0,
        "cy": 48.0,
        "depth_scale": 1.0,
    }
    assert len(rows) == len(GTS)
    assert "3/3 images" in stream.getvalue()
    back = read_results_csv(tmp_path / "results.csv")
    assert [(r.scene_id, r.im_id, r.obj_id) for r in back] == [
        (r.scene_id, r.im_id, r.obj_id) for r in rows
    ]
    t = json.loads((tmp_path / "timings.json").read_text())
    assert t["stages_ms"]["pose"] == [3.0, 3.0, 3.0]
    assert len(timings.per_image_s) == 3


def test_run_eval_targets_and_failures(dataset: Path) -> None:
    def failing(rgb: bytes, depth: bytes | None, camera: dict[str, float]) -> list:
        raise GeometryError("no pose")

    timings = RunTimings()
    rows = run_eval(
        dataset, targets=[Target(2, 3, 1, 1)], estimator=failing, progress=None, timings=timings
    )
    assert rows == []
    assert timings.failures == [
        {"scene_id": 2, "im_id": 3, "error": "GeometryError", "detail": "no pose"}
    ]


def test_as_estimate_accepts_tuples_and_checks_shapes() -> None:
    e = as_estimate((5, 0.5, np.eye(3).tolist(), [1, 2, 3]))
    assert e.obj_id == 5 and e.t_cam_from_obj_mm.tolist() == [1.0, 2.0, 3.0]
    assert as_estimate((5, 0.5, np.eye(3), [1, 2, 3], {"total": 1.0})).timings_ms == {"total": 1.0}
    with pytest.raises(ShapeError):
        as_estimate((5, 0.5, np.eye(2), [1, 2, 3]))
    with pytest.raises(ShapeError):
        as_estimate((5,))


def test_speed_summary() -> None:
    s = speed_summary([0.5, 0.25, -1.0], {"pose": [1.0, 3.0, 2.0]})
    assert s["images_timed"] == 2
    assert s["images_per_s"] == pytest.approx(2 / 0.75)
    assert s["stage_median_ms"] == {"pose": 2.0}
