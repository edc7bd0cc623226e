"""Detector kinds' decode steps: YOLOv8 raw head, end-to-end outputs, class-wise NMS."""

from __future__ import annotations

import numpy as np
import pytest

from service.errors import InferenceError
from service.kinds.detect import (
    DecodeParams,
    decode_end2end,
    decode_yolov8,
    detections_from_end2end,
    detections_from_yolov8,
    nms_classwise,
)


def head(anchors: list[tuple[float, float, float, float, int, float]], c: int) -> np.ndarray:
    out = np.zeros((4 + c, len(anchors)), np.float32)
    for a, (cx, cy, w, h, cls, s) in enumerate(anchors):
        out[:4, a] = [cx, cy, w, h]
        out[4 + cls, a] = s
    return out


def test_yolov8_keeps_confident_anchors_and_suppresses_duplicates() -> None:
    raw = head(
        [
            (50, 50, 20, 20, 0, 0.9),
            (51, 50, 20, 20, 0, 0.8),
            (51, 50, 20, 20, 1, 0.7),
            (200, 100, 10, 30, 1, 0.6),
            (10, 10, 5, 5, 0, 0.1),
        ],
        c=2,
    )
    det = decode_yolov8(
        raw, num_classes=2, score_threshold=0.25, iou_threshold=0.5, max_detections=10
    )
    assert det.scores.tolist() == pytest.approx([0.9, 0.7, 0.6])
    assert det.class_idx.tolist() == [0, 1, 1]  # NMS is class-wise: the class-1 twin survives
    np.testing.assert_allclose(det.boxes_xyxy[0], [40, 40, 60, 60])


def test_yolov8_max_detections_and_shape_check() -> None:
    raw = head([(10 * i + 5, 5, 4, 4, 0, 0.5 + i / 100) for i in range(20)], c=1)
    det = decode_yolov8(
        raw, num_classes=1, score_threshold=0.25, iou_threshold=0.5, max_detections=5
    )
    assert len(det) == 5 and det.scores[0] == pytest.approx(0.69)
    with pytest.raises(InferenceError, match=r"\[4\+3, A\]"):
        decode_yolov8(raw, num_classes=3, score_threshold=0.2, iou_threshold=0.5, max_detections=5)


def test_yolov8_ignores_nan_and_degenerate_boxes() -> None:
    raw = head([(50, 50, 20, 20, 0, 0.9), (60, 60, 0, 20, 0, 0.9)], c=1)
    raw[0, 0] = np.nan
    det = decode_yolov8(
        raw, num_classes=1, score_threshold=0.25, iou_threshold=0.5, max_detections=5
    )
    assert len(det) == 0


def test_end2end_filters_padding_and_bad_labels() -> None:
    boxes = np.array([[0, 0, 10, 10], [5, 5, 20, 20], [0, 0, 1, 1], [1, 1, 2, 2]], np.float32)
    scores = np.array([0.3, 0.9, 0.0, 0.8], np.float32)
    labels = np.array([1, 0, 0, 7])
    det = decode_end2end(
        boxes, scores, labels, num_classes=2, score_threshold=0.25, max_detections=10
    )
    assert det.scores.tolist() == pytest.approx([0.9, 0.3]) and det.class_idx.tolist() == [0, 1]


def test_nms_of_nothing() -> None:
    assert nms_classwise(np.zeros((0, 4)), np.zeros(0), np.zeros(0, np.int64), 0.5).size == 0


PARAMS = DecodeParams(num_classes=2, score_threshold=0.25, iou_threshold=0.5, max_detections=10)


def test_the_yolov8_step_reads_its_one_output_whatever_its_name() -> None:
    raw = head([(50, 50, 20, 20, 1, 0.9)], c=2)
    det = detections_from_yolov8({"anything": raw}, PARAMS)
    assert det.class_idx.tolist() == [1]
    np.testing.assert_allclose(det.boxes_xyxy, [[40, 40, 60, 60]])
    with pytest.raises(InferenceError, match="one output, got 2"):
        detections_from_yolov8({"a": raw, "b": raw}, PARAMS)


def test_the_end2end_step_reads_boxes_scores_labels() -> None:
    out = {
        "boxes": np.array([[0, 0, 10, 10], [5, 5, 20, 20]], np.float32),
        "scores": np.array([0.3, 0.9], np.float32),
        "labels": np.array([1, 0], np.int64),
    }
    det = detections_from_end2end(out, PARAMS)
    assert det.scores.tolist() == pytest.approx([0.9, 0.3]) and det.class_idx.tolist() == [0, 1]
