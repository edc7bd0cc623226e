"""Tests of service.eval.matching: BOP's greedy matching rules."""

from __future__ import annotations

import numpy as np
import pytest

from service.eval.matching import assign_greedy, box_iou, match_greedy, score_order


def test_highest_score_chooses_first() -> None:
    # Both estimates are best on gt 0; the higher score takes it, the other falls back to gt 1.
    errors = [[1.0, 4.0], [0.5, 3.0]]
    assert match_greedy(errors, [0.9, 0.95], 5.0).tolist() == [1, 0]
    assert match_greedy(errors, [0.9, 0.95], 2.0).tolist() == [-1, 0]


def test_threshold_is_strict_and_nan_never_matches() -> None:
    assert match_greedy([[2.0]], [1.0], 2.0).tolist() == [-1]
    assert match_greedy([[np.nan]], [1.0], 10.0).tolist() == [-1]


def test_invalid_gts_cannot_be_matched() -> None:
    errors = [[0.1, 0.2]]
    assert match_greedy(errors, [1.0], 1.0, gt_valid=[False, True]).tolist() == [1]
    assert match_greedy(errors, [1.0], 1.0, gt_valid=[False, False]).tolist() == [-1]


def test_top_k_only() -> None:
    errors = [[0.1], [0.2], [0.3]]
    # Only the top-scored estimate is considered; it is the worst one here.
    assert match_greedy(errors, [0.1, 0.2, 0.9], 0.25, max_ests=1).tolist() == [-1, -1, -1]
    assert score_order([0.3, 0.9, 0.3], 2).tolist() == [1, 0]  # stable on ties


def test_assign_greedy_has_no_threshold() -> None:
    assert assign_greedy([[100.0, 50.0]], [1.0]).tolist() == [1]


def test_box_iou() -> None:
    assert box_iou([0, 0, 10, 10], [0, 0, 10, 10]) == pytest.approx(1.0)
    assert box_iou([0, 0, 10, 10], [5, 0, 10, 10]) == pytest.approx(50 / 150)
    assert box_iou([0, 0, 10, 10], [20, 20, 5, 5]) == 0.0
