"""The ``ssd`` detector kind: anchor decoding, OpenCV's class-wise NMS, and a store using it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from service.errors import InferenceError, ManifestError
from service.kinds.detect import DecodeParams
from service.kinds.ssd import anchor_boxes_xyxy, decode_ssd, detections_from_ssd
from service.store.loader import load_model, onnx_session_factory
from service.testing.stores import Scenario
from tests.conftest import store_with_detector, the_scene_pose

ANCHORS = np.array([[50.0, 40.0, 20.0, 10.0], [100.0, 100.0, 40.0, 40.0]])


def logit(p: float) -> float:
    return float(np.log(p / (1 - p)))


def test_zero_deltas_give_the_anchors() -> None:
    boxes = anchor_boxes_xyxy(np.zeros((2, 4)), ANCHORS)
    np.testing.assert_allclose(boxes, [[40, 35, 60, 45], [80, 80, 120, 120]])


def test_deltas_move_by_anchor_sizes_and_scale_exponentially() -> None:
    deltas = np.array([[0.5, -1.0, np.log(2.0), 0.0], [0.0, 0.0, 0.0, np.log(0.5)]])
    boxes = anchor_boxes_xyxy(deltas, ANCHORS)
    # centre (50 + 0.5*20, 40 - 1*10) = (60, 30), size (40, 10); centre (100, 100), size (40, 20)
    np.testing.assert_allclose(boxes, [[40, 25, 80, 35], [80, 90, 120, 110]])


def test_huge_size_deltas_stay_finite() -> None:
    boxes = anchor_boxes_xyxy(np.array([[0.0, 0.0, 1e6, 1e6]]), ANCHORS[:1])
    assert np.all(np.isfinite(boxes))


def decode(deltas: np.ndarray, logits: np.ndarray, anchors: np.ndarray, **kw: float) -> object:
    params = {"score_threshold": 0.5, "iou_threshold": 0.4, "max_detections": 10, **kw}
    return decode_ssd(deltas, logits, anchors, num_classes=logits.shape[1], **params)


def test_decode_keeps_the_best_class_above_the_threshold_and_suppresses_overlaps() -> None:
    anchors = np.array(
        [[50, 50, 20, 20], [51, 50, 20, 20], [51, 50, 20, 20], [150, 150, 30, 30], [10, 10, 5, 5]],
        dtype=np.float64,
    )
    logits = np.full((5, 2), -10.0)
    logits[0, 0] = logit(0.9)  # kept
    logits[1, 0] = logit(0.8)  # same class, overlaps anchor 0: suppressed
    logits[2, 1] = logit(0.7)  # overlaps, but another class: kept
    logits[3, 1] = logit(0.6)  # kept
    logits[4, 0] = logit(0.3)  # under the threshold
    det = decode(np.zeros((5, 4)), logits, anchors)
    np.testing.assert_allclose(det.scores, [0.9, 0.7, 0.6])
    np.testing.assert_array_equal(det.class_idx, [0, 1, 1])
    np.testing.assert_allclose(det.boxes_xyxy[0], [40, 40, 60, 60])
    assert len(decode(np.zeros((5, 4)), logits, anchors, max_detections=1)) == 1
    assert len(decode(np.zeros((5, 4)), np.full((5, 2), -10.0), anchors)) == 0


def test_decode_drops_non_finite_rows_and_checks_shapes() -> None:
    logits = np.array([[logit(0.9)], [np.nan]])
    deltas = np.array([[np.nan, 0, 0, 0], [0, 0, 0, 0]])
    assert len(decode(deltas, logits, ANCHORS)) == 0
    with pytest.raises(InferenceError):
        decode(np.zeros((3, 4)), np.zeros((2, 1)), ANCHORS)


def test_the_decode_step_reads_the_three_outputs() -> None:
    outputs = {
        "box_deltas": np.zeros((2, 4), np.float32),
        "class_logits": np.array([[logit(0.9)], [-9.0]], np.float32),
        "anchors": ANCHORS.astype(np.float32),
    }
    det = detections_from_ssd(outputs, DecodeParams(1, 0.5, 0.5, 10))
    np.testing.assert_allclose(det.boxes_xyxy, [[40, 35, 60, 45]])


async def test_a_store_with_an_ssd_detector_serves_the_same_poses(
    scenario: Scenario, tmp_path: Path
) -> None:
    pose = await the_scene_pose(store_with_detector(scenario, tmp_path, "ssd"), scenario)
    # the fixture's second, shifted anchor is suppressed: one pose, of the first anchor's score
    assert pose["detection_score"] == pytest.approx(0.9, abs=1e-6)


def test_an_ssd_manifest_whose_class_axis_disagrees_is_refused(
    scenario: Scenario, tmp_path: Path
) -> None:
    store = store_with_detector(scenario, tmp_path, "ssd")
    path = store / "models/det/manifest.json"
    manifest = json.loads(path.read_text())
    manifest["outputs"][1]["shape"] = [-1, 16, 3]
    path.write_text(json.dumps(manifest))
    with pytest.raises(ManifestError, match="class_logits"):
        load_model(store / "models/det", onnx_session_factory(1, 1))
    manifest["outputs"][1]["shape"] = [-1, 15, 1]
    path.write_text(json.dumps(manifest))
    with pytest.raises(ManifestError, match="anchor count"):
        load_model(store / "models/det", onnx_session_factory(1, 1))
