"""Detector kinds' decode steps: one image's raw outputs -> boxes (YOLOv8 raw head, end-to-end).

Boxes stay in the detector's input pixels; the pipeline maps them back through the letterbox.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from service.errors import InferenceError


@dataclass(frozen=True)
class Detections:
    """Boxes of one image; ``boxes_xyxy`` in the detector's input pixels until mapped back."""

    boxes_xyxy: np.ndarray  # (N, 4) float64
    scores: np.ndarray  # (N,) float64
    class_idx: np.ndarray  # (N,) int64

    def __len__(self) -> int:
        return len(self.scores)


@dataclass(frozen=True)
class DecodeParams:
    """A detector manifest's class count and ``postprocess`` thresholds: the keyword arguments
    of the decode functions (``end2end`` has no NMS and takes all but ``iou_threshold``)."""

    num_classes: int
    score_threshold: float
    iou_threshold: float
    max_detections: int


def usable_boxes(boxes_xyxy: np.ndarray, scores: np.ndarray, score_threshold: float) -> np.ndarray:
    """(N,) bool: a finite score of at least ``score_threshold`` and a finite box
    ``(N, 4) x1, y1, x2, y2`` of positive width and height."""
    return (
        np.isfinite(scores)
        & (scores >= score_threshold)
        & np.all(np.isfinite(boxes_xyxy), axis=1)
        & (boxes_xyxy[:, 2] > boxes_xyxy[:, 0])
        & (boxes_xyxy[:, 3] > boxes_xyxy[:, 1])
    )


def nms_classwise(
    boxes_xyxy: np.ndarray, scores: np.ndarray, class_idx: np.ndarray, iou_threshold: float
) -> np.ndarray:
    """Greedy NMS within each class; returns kept indices by descending score."""
    if len(scores) == 0:
        return np.zeros(0, dtype=np.int64)
    # shifting each class far apart makes one pass class-wise
    span = float(boxes_xyxy.max() - boxes_xyxy.min()) + 1.0
    shift = (class_idx.astype(np.float64) * span)[:, None]
    b = boxes_xyxy + shift
    area = np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)
    order = np.argsort(-scores, kind="stable")
    keep: list[int] = []
    while order.size:
        i = int(order[0])
        keep.append(i)
        rest = order[1:]
        xx1 = np.maximum(b[i, 0], b[rest, 0])
        yy1 = np.maximum(b[i, 1], b[rest, 1])
        xx2 = np.minimum(b[i, 2], b[rest, 2])
        yy2 = np.minimum(b[i, 3], b[rest, 3])
        inter = np.clip(xx2 - xx1, 0, None) * np.clip(yy2 - yy1, 0, None)
        iou = inter / np.maximum(area[i] + area[rest] - inter, 1e-12)
        order = rest[iou <= iou_threshold]
    return np.asarray(keep, dtype=np.int64)


def decode_yolov8(
    raw: np.ndarray,
    *,
    num_classes: int,
    score_threshold: float,
    iou_threshold: float,
    max_detections: int,
) -> Detections:
    """One image's raw head ``(4 + C, A)``: cx, cy, w, h (input px) then C class scores in 0..1."""
    if raw.ndim != 2 or raw.shape[0] != 4 + num_classes:
        raise InferenceError(
            f"detector output must be [4+{num_classes}, A] per image, got {list(raw.shape)}"
        )
    raw = raw.astype(np.float64, copy=False)
    cls_scores = np.clip(raw[4:], 0.0, 1.0)  # the contract says 0..1; NaN stays NaN
    best = cls_scores.argmax(axis=0)
    score = cls_scores[best, np.arange(raw.shape[1])]
    keep = np.flatnonzero(np.isfinite(score) & (score >= score_threshold))
    cx, cy, w, h = raw[0, keep], raw[1, keep], raw[2, keep], raw[3, keep]
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], axis=1)
    ok = np.all(np.isfinite(boxes), axis=1) & (w > 0) & (h > 0)
    boxes, score, cls = boxes[ok], score[keep][ok], best[keep][ok]
    kept = nms_classwise(boxes, score, cls, iou_threshold)[:max_detections]
    return Detections(boxes[kept], score[kept], cls[kept].astype(np.int64))


def decode_end2end(
    boxes: np.ndarray,
    scores: np.ndarray,
    labels: np.ndarray,
    *,
    num_classes: int,
    score_threshold: float,
    max_detections: int,
) -> Detections:
    """One image's ``boxes (M, 4)`` xyxy input px, ``scores (M,)``, ``labels (M,)`` class index."""
    if boxes.ndim != 2 or boxes.shape[1] != 4 or scores.shape != boxes.shape[:1]:
        raise InferenceError(
            f"end2end outputs must be boxes [M,4], scores [M], got {list(boxes.shape)}, "
            f"{list(scores.shape)}"
        )
    labels = labels.reshape(-1).astype(np.int64)
    s = np.clip(scores.astype(np.float64), 0.0, 1.0)
    b = boxes.astype(np.float64)
    ok = usable_boxes(b, s, score_threshold) & (labels >= 0) & (labels < num_classes)
    order = np.flatnonzero(ok)[np.argsort(-s[ok], kind="stable")][:max_detections]
    return Detections(b[order], s[order], labels[order])


def detections_from_yolov8(outputs: dict[str, np.ndarray], p: DecodeParams) -> Detections:
    """The decode step of ``yolov8``: its one output, whatever its name, is the raw head."""
    if len(outputs) != 1:
        raise InferenceError(f"a yolov8 detector has one output, got {len(outputs)}")
    (raw,) = outputs.values()
    return decode_yolov8(raw, **asdict(p))


def detections_from_end2end(outputs: dict[str, np.ndarray], p: DecodeParams) -> Detections:
    """The decode step of ``end2end``: ``boxes``, ``scores``, ``labels``, no NMS."""
    return decode_end2end(
        outputs["boxes"],
        outputs["scores"],
        outputs["labels"],
        num_classes=p.num_classes,
        score_threshold=p.score_threshold,
        max_detections=p.max_detections,
    )
