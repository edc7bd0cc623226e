"""Size scores: 3D IoU at 50/75% and scale error of sized estimates against the true boxes."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from service.eval.bop_io import GtInstance, Target
from service.eval.sizes import SizedPose, size_scores

INFO = {3: {"min_x": -20.0, "min_y": -10.0, "min_z": 0.0, "size_x": 40.0, "size_y": 20.0,
            "size_z": 30.0}}  # fmt: skip
SIZE = np.array([40.0, 20.0, 30.0])
R = cv2.Rodrigues(np.array([0.2, 0.4, -0.1]))[0]
T = np.array([10.0, -20.0, 700.0])
GTS = {(1, 0): [GtInstance(3, R, T, 0.9)], (1, 1): [GtInstance(3, R, T, 0.5)]}
TARGETS = [Target(1, 0, 3, 1), Target(1, 1, 3, 1)]


def test_exact_sizes_score_one_and_a_missing_estimate_zero() -> None:
    poses = {(1, 0): [SizedPose(3, 0.9, R, T, SIZE)], (1, 1): []}
    s = size_scores(TARGETS, GTS, poses, INFO)
    assert s == {
        "targets": 2,
        "matched": 1,
        "iou50": 0.5,
        "iou75": 0.5,
        "median_scale_error": pytest.approx(0.0),
    }


def test_a_box_20_percent_too_large_passes_50_not_75() -> None:
    """Same centre, every side x1.2: IoU = 1 / 1.2^3 = 0.58; scale error 0.2."""
    poses = {
        (1, 0): [SizedPose(3, 0.2, R, T + 500.0, SIZE), SizedPose(3, 0.9, R, T, 1.2 * SIZE)],
        (1, 1): [SizedPose(3, 0.9, R, T, 1.2 * SIZE)],
    }
    s = size_scores(TARGETS, GTS, poses, INFO)
    assert s is not None
    assert s["iou50"] == 1.0 and s["iou75"] == 0.0
    assert s["median_scale_error"] == pytest.approx(0.2)


def test_no_sized_estimate_at_all_gives_none() -> None:
    assert size_scores(TARGETS, GTS, {(1, 0): [], (1, 1): []}, INFO) is None
