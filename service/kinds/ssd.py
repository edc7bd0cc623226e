"""The ``ssd`` detector kind's decode step: anchor-relative box deltas + class logits -> boxes.

The graph emits its own anchors (``anchors`` [B,A,4], in network-input pixels), so decoding
needs nothing from the manifest but the class count and the ``postprocess`` thresholds
(docs/model-contracts.md).
"""

from __future__ import annotations

from dataclasses import asdict

import cv2
import numpy as np

from service.errors import InferenceError
from service.kinds.detect import DecodeParams, Detections, usable_boxes

# exp() of a width or height delta is capped here (the TF Object Detection API's box coder
# has no cap; a garbage delta would give an infinite box)
_MAX_LOG_SIZE = float(np.log(1000.0))


def anchor_boxes_xyxy(deltas: np.ndarray, anchors: np.ndarray) -> np.ndarray:
    """Boxes from one image's deltas and anchors.

    Args:
        deltas: (A, 4) ``dx, dy, dw, dh``: the centre moves by ``dx`` anchor widths and ``dy``
            anchor heights, the size is the anchor's times ``exp(dw)``, ``exp(dh)``.
        anchors: (A, 4) ``cx, cy, w, h`` in network-input pixels.

    Returns:
        (A, 4) float64 ``x1, y1, x2, y2`` in network-input pixels.
    """
    d = deltas.astype(np.float64)
    a = anchors.astype(np.float64)
    cx = a[:, 0] + d[:, 0] * a[:, 2]
    cy = a[:, 1] + d[:, 1] * a[:, 3]
    w = a[:, 2] * np.exp(np.minimum(d[:, 2], _MAX_LOG_SIZE))
    h = a[:, 3] * np.exp(np.minimum(d[:, 3], _MAX_LOG_SIZE))
    return np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)


def decode_ssd(
    deltas: np.ndarray,
    logits: np.ndarray,
    anchors: np.ndarray,
    *,
    num_classes: int,
    score_threshold: float,
    iou_threshold: float,
    max_detections: int,
) -> Detections:
    """One image's ``deltas (A, 4)``, ``logits (A, C)``, ``anchors (A, 4)`` -> boxes in input
    pixels: each anchor's best class (sigmoid score), the threshold, OpenCV's class-wise NMS."""
    a = len(anchors)
    if deltas.shape != (a, 4) or anchors.shape != (a, 4) or logits.shape != (a, num_classes):
        raise InferenceError(
            f"ssd outputs must be box_deltas [A,4], class_logits [A,{num_classes}], anchors "
            f"[A,4]; got {list(deltas.shape)}, {list(logits.shape)}, {list(anchors.shape)}"
        )
    z = logits.astype(np.float64)
    best = z.argmax(axis=1)
    with np.errstate(over="ignore"):
        score = 1.0 / (1.0 + np.exp(-z[np.arange(a), best]))
    boxes = anchor_boxes_xyxy(deltas, anchors)
    idx = np.flatnonzero(usable_boxes(boxes, score, score_threshold))
    if idx.size == 0:
        return Detections(np.zeros((0, 4)), np.zeros(0), np.zeros(0, np.int64))
    b = boxes[idx]
    xywh = np.stack([b[:, 0], b[:, 1], b[:, 2] - b[:, 0], b[:, 3] - b[:, 1]], axis=1)
    kept = cv2.dnn.NMSBoxesBatched(
        xywh.tolist(), score[idx].tolist(), best[idx].tolist(), -1.0, iou_threshold
    )
    order = idx[np.asarray(kept, dtype=np.int64).reshape(-1)][:max_detections]
    return Detections(boxes[order], score[order], best[order].astype(np.int64))


def detections_from_ssd(outputs: dict[str, np.ndarray], p: DecodeParams) -> Detections:
    """The decode step of ``ssd``: ``box_deltas``, ``class_logits``, ``anchors``."""
    return decode_ssd(
        outputs["box_deltas"], outputs["class_logits"], outputs["anchors"], **asdict(p)
    )
