"""Tests of service.eval.detections: detector recall of detection boxes on visible gt boxes."""

from __future__ import annotations

import numpy as np
import pytest

from service.eval.bop_io import GtInstance, Target
from service.eval.detections import Detection, detector_recall


def gt(obj_id: int, box_xywh: tuple[float, float, float, float], visib: float = 1.0) -> GtInstance:
    return GtInstance(obj_id, np.eye(3), np.array([0.0, 0.0, 500.0]), visib, box_xywh)


IMG = (1, 0)
GTS = {IMG: [gt(1, (10, 10, 40, 20)), gt(2, (100, 50, 30, 30)), gt(2, (0, 0, 5, 5), 0.02)]}
TARGETS = [Target(1, 0, 1, 1), Target(1, 0, 2, 1)]


def test_exact_boxes_are_all_found() -> None:
    dets = {IMG: [Detection(1, 0.9, (10, 10, 50, 30)), Detection(2, 0.8, (100, 50, 130, 80))]}
    res = detector_recall(TARGETS, GTS, dets)
    assert res["recall"] == 1.0 and res["true_positives"] == 2 and res["targets"] == 2
    assert res["false_positives"] == 0 and res["false_positives_per_image"] == 0.0
    assert res["per_object"] == {
        "1": {"n_targets": 1, "recall": 1.0},
        "2": {"n_targets": 1, "recall": 1.0},
    }


def test_iou_below_half_is_a_miss_and_a_false_positive() -> None:
    # IoU of (10, 10, 50, 30) and (30, 10, 70, 30) is 1/3
    dets = {IMG: [Detection(1, 0.9, (30, 10, 70, 30))]}
    res = detector_recall(TARGETS, GTS, dets)
    assert res["per_object"]["1"]["recall"] == 0.0 and res["per_object"]["2"]["recall"] == 0.0
    assert res["recall"] == 0.0 and res["false_positives"] == 1


def test_duplicates_wrong_objects_and_invisible_gts() -> None:
    dets = {
        IMG: [
            Detection(1, 0.5, (10, 10, 50, 30)),  # a duplicate, lower score: false positive
            Detection(1, 0.9, (11, 10, 51, 30)),  # the match
            Detection(5, 0.7, (10, 10, 50, 30)),  # an object that is not in the image
            Detection(2, 0.6, (0, 0, 5, 5)),  # the 2% visible gt: not required, ignored
        ]
    }
    res = detector_recall(TARGETS, GTS, dets)
    assert res["per_object"]["1"]["recall"] == 1.0 and res["per_object"]["2"]["recall"] == 0.0
    assert res["recall"] == pytest.approx(0.5)
    assert res["false_positives"] == 2


def test_no_detections_and_no_targets() -> None:
    res = detector_recall(TARGETS, GTS, {})
    assert res["recall"] == 0.0 and res["false_positives"] == 0 and res["images"] == 1
    empty = detector_recall([], {}, {})
    assert empty["recall"] is None and empty["false_positives_per_image"] is None


def test_a_visibility_floor_drops_the_less_visible_targets_without_counting_their_hits() -> None:
    gts = {IMG: [gt(1, (10, 10, 40, 20), 0.25), gt(2, (100, 50, 30, 30), 0.6)]}
    found = {IMG: [Detection(1, 0.9, (10, 10, 50, 30))]}  # only the 25% visible object
    every = detector_recall(TARGETS, gts, found)
    assert every["recall"] == pytest.approx(0.5) and every["min_visib"] == 0.0
    floor = detector_recall(TARGETS, gts, found, min_visib=0.3)
    assert floor["targets"] == 1 and floor["recall"] == 0.0
    assert floor["false_positives"] == 0  # its hit on the 25% visible object is not a miss
    assert floor["per_object"]["1"] == {"n_targets": 0, "recall": None}
    found[IMG].append(Detection(2, 0.8, (100, 50, 130, 80)))
    assert detector_recall(TARGETS, gts, found, min_visib=0.3)["recall"] == 1.0
