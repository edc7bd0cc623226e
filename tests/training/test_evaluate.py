"""Decoding and scoring helpers of training/evaluate.py."""

from __future__ import annotations

import numpy as np

from training.evaluate import decode_yolov8, iou_xyxy, kabsch_w, nms


def test_decode_keeps_best_class_and_suppresses_duplicates() -> None:
    A, C = 5, 8
    out = np.zeros((4 + C, A), np.float32)
    # anchors 0 and 1: the same box of class 3; anchor 2: a class-5 box; 3, 4: below threshold
    out[:4, 0] = [50, 50, 20, 20]
    out[:4, 1] = [51, 50, 20, 20]
    out[:4, 2] = [100, 80, 30, 10]
    out[4 + 3, 0], out[4 + 3, 1], out[4 + 5, 2] = 0.9, 0.8, 0.7
    out[4 + 1, 3:] = 0.1
    dets = decode_yolov8(out, score_thr=0.3, iou_thr=0.5)
    assert sorted((c, round(s, 2)) for c, s, _ in dets) == [(3, 0.9), (5, 0.7)]
    box = next(b for c, _, b in dets if c == 3)
    assert np.allclose(box, [40, 40, 60, 60])


def test_nms_and_iou() -> None:
    boxes = np.array([[0, 0, 10, 10], [1, 1, 11, 11], [20, 20, 30, 30]], np.float64)
    assert nms(boxes, np.array([0.5, 0.9, 0.4]), 0.5) == [1, 2]
    assert iou_xyxy(boxes[0], boxes[0]) == 1.0 and iou_xyxy(boxes[0], boxes[2]) == 0.0


def test_weighted_kabsch_recovers_a_pose() -> None:
    rng = np.random.default_rng(0)
    src = rng.normal(size=(9, 3)) * 50
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    x, y, z, w = q
    R = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    t = np.array([10.0, -20.0, 700.0])
    R_est, t_est = kabsch_w(src, src @ R.T + t, np.ones(9))
    assert np.allclose(R_est, R, atol=1e-9) and np.allclose(t_est, t, atol=1e-6)
