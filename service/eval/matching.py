"""Matching pose estimates to ground-truth instances of one object in one image.

BOP rule (bop_toolkit ``pose_matching.match_poses``): estimates are visited in order of
decreasing score (ties keep their input order), only the top ``max_ests`` are considered; each
takes, among the valid ground-truth instances not matched yet, the one with the smallest error,
provided that error is **strictly below** the threshold. Each estimate matches at most one
ground truth and vice versa. :func:`assign_greedy` is the same walk without a threshold (every
estimate takes its nearest free valid gt), used for the classic per-instance metrics.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.errors import ShapeError

__all__ = ["score_order", "match_greedy", "assign_greedy", "box_iou", "count_box_matches"]


def score_order(scores: ArrayLike, max_ests: int | None = None) -> NDArray[np.int64]:
    """Indices of the estimates by decreasing score (stable), cut to the first ``max_ests``."""
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    order = np.argsort(-s, kind="stable")
    return order if max_ests is None else order[: max(0, max_ests)]


def _check(
    errors: ArrayLike, scores: ArrayLike, gt_valid: ArrayLike | None
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    e = np.asarray(errors, dtype=np.float64)
    s = np.asarray(scores, dtype=np.float64).reshape(-1)
    if e.ndim != 2 or e.shape[0] != s.size:
        raise ShapeError(
            f"errors must be (E, G) with E = len(scores), got {e.shape}", field="errors"
        )
    v = np.ones(e.shape[1], bool) if gt_valid is None else np.asarray(gt_valid, bool).reshape(-1)
    if v.size != e.shape[1]:
        raise ShapeError("gt_valid must have one flag per ground truth", field="gt_valid")
    return e, s, v


def match_greedy(
    errors: ArrayLike,
    scores: ArrayLike,
    threshold: float,
    gt_valid: ArrayLike | None = None,
    max_ests: int | None = None,
) -> NDArray[np.int64]:
    """BOP greedy matching under one threshold.

    Args:
        errors: (E, G) error of estimate e w.r.t. ground truth g (any unit; NaN = no match).
        scores: (E,) confidence of each estimate.
        threshold: an estimate matches a gt only when its error is ``< threshold``.
        gt_valid: (G,) bool, gts that may be matched (default all).
        max_ests: consider only the top-scored ``max_ests`` estimates (None = all).

    Returns:
        (E,) int64: matched gt index per estimate, -1 when unmatched or not considered.
    """
    e, s, valid = _check(errors, scores, gt_valid)
    free = valid.copy()
    out = np.full(e.shape[0], -1, dtype=np.int64)
    for i in score_order(s, max_ests):
        cand = np.where(free & (e[i] < threshold), e[i], np.inf)
        if cand.size and np.isfinite(cand.min()):
            g = int(np.argmin(cand))
            out[i] = g
            free[g] = False
    return out


def assign_greedy(
    errors: ArrayLike,
    scores: ArrayLike,
    gt_valid: ArrayLike | None = None,
    max_ests: int | None = None,
) -> NDArray[np.int64]:
    """Threshold-free greedy assignment: the same walk as :func:`match_greedy` with an infinite
    threshold (finite errors only). Returns (E,) gt index per estimate or -1."""
    return match_greedy(errors, scores, np.inf, gt_valid, max_ests)


def box_iou(a: ArrayLike, b: ArrayLike) -> float:
    """IoU of two boxes given as (x, y, w, h) px (bop_toolkit ``misc.iou``)."""
    ax, ay, aw, ah = (float(v) for v in np.asarray(a).reshape(4))
    bx, by, bw, bh = (float(v) for v in np.asarray(b).reshape(4))
    iw = min(ax + aw, bx + bw) - max(ax, bx)
    ih = min(ay + ah, by + bh) - max(ay, by)
    if iw <= 0 or ih <= 0:
        return 0.0
    inter = iw * ih
    return inter / (aw * ah + bw * bh - inter)


def count_box_matches(
    iou: ArrayLike, order: ArrayLike, gt_valid: ArrayLike, threshold: float
) -> tuple[int, int]:
    """(true positives, false positives) of greedy detection matching.

    Estimates are visited in ``order``; each takes the free gt with the highest IoU when that
    IoU is >= ``threshold``. Taking a valid gt is a true positive, taking another gt is neither,
    and taking none is a false positive (bop_toolkit ``score.calc_pose_detection_scores``).

    Args:
        iou: (E, G) IoU of estimate e's box with gt g's box.
        order: indices of the estimates to visit, best first.
        gt_valid: (G,) bool, the gts that count.
    """
    m = np.asarray(iou, dtype=np.float64)
    valid = np.asarray(gt_valid, bool).reshape(-1)
    if m.ndim != 2 or m.shape[1] != valid.size:
        raise ShapeError(f"iou must be (E, {valid.size}), got {m.shape}", field="iou")
    free = np.ones(valid.size, bool)
    tp = fp = 0
    for i in np.asarray(order, dtype=np.int64).reshape(-1):
        cand = np.where(free & (m[i] >= threshold), m[i], -1.0)
        if cand.size and cand.max() >= threshold:
            g = int(np.argmax(cand))
            free[g] = False
            tp += int(valid[g])
        else:
            fp += 1
    return tp, fp
