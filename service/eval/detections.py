"""Detector recall: the detection boxes an estimator returns against the visible gt boxes.

The pose scores (``scoring``) say how good the poses are; this says whether the detector found
the objects at all, from the detection box behind each estimate (the service returns it as
``bbox_xyxy``). Rules: for each target (image, object, ``inst_count``) the valid gts are
``scoring.valid_gts``'s; the image's detections of the object, by decreasing score, each take the
free gt of that object whose visible box (scene_gt_info ``bbox_visib``) overlaps it most, when
that IoU (``matching.box_iou``) is >= 0.5. Matched to a valid gt: true positive; to another gt:
ignored; unmatched: false positive. Recall = true positives / valid gts. Only target images count.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from service.eval.bop_io import GtInstance, Target
from service.eval.matching import box_iou, count_box_matches, score_order
from service.eval.scoring import DET_IOU, valid_gts

__all__ = ["Detection", "detector_recall", "DET_IOU"]


@dataclass(frozen=True)
class Detection:
    """One detection: object id, score and box ``(x1, y1, x2, y2)`` in image pixels."""

    obj_id: int
    score: float
    box_xyxy: tuple[float, float, float, float]


def _match(
    dets: Sequence[Detection], gts: Sequence[GtInstance], valid: np.ndarray
) -> tuple[int, int]:
    """(true positives, false positives) of one object's detections in one image."""
    iou = np.zeros((len(dets), len(gts)))
    for i, d in enumerate(dets):
        x1, y1, x2, y2 = d.box_xyxy
        for k, g in enumerate(gts):
            if g.bbox_visib:
                iou[i, k] = box_iou((x1, y1, x2 - x1, y2 - y1), g.bbox_visib)
    return count_box_matches(iou, score_order([d.score for d in dets]), valid, DET_IOU)


def detector_recall(
    targets: Sequence[Target],
    gts: Mapping[tuple[int, int], Sequence[GtInstance]],
    detections: Mapping[tuple[int, int], Sequence[Detection]],
    *,
    min_visib: float = 0.0,
) -> dict[str, Any]:
    """Detector recall and false positives, overall and per object, as a JSON-ready dict.

    Args:
        targets: the evaluation targets (one per image and object).
        gts: (scene_id, im_id) -> the image's gt instances (``BopDataset.gt``), every target
            image included.
        detections: (scene_id, im_id) -> the image's detections (missing: none).
        min_visib: only valid gts at least this visible count (e.g. 0.3, a detection benchmark's
            rule); a detection that takes a less visible gt is neither a hit nor a false
            positive.

    Returns:
        ``{iou_threshold, min_visib, recall, true_positives, targets, false_positives, images,
        false_positives_per_image, per_object: {obj_id: {n_targets, recall}}}``; recalls are
        fractions (None without targets).
    """
    inst = {(t.scene_id, t.im_id, t.obj_id): t.inst_count for t in targets}
    images = sorted({(t.scene_id, t.im_id) for t in targets})
    n_valid: dict[int, int] = {}
    tps: dict[int, int] = {}
    fp_all = 0
    for img in images:
        image_gts = gts[img]
        dets = detections.get(img, [])
        for obj in sorted({g.obj_id for g in image_gts} | {d.obj_id for d in dets}):
            obj_gts = [g for g in image_gts if g.obj_id == obj]
            count = inst.get((*img, obj), 0)
            visib = np.array([g.visib_fract for g in obj_gts])
            valid = valid_gts(visib, count) & (visib >= min_visib)
            tp, fp = _match([d for d in dets if d.obj_id == obj], obj_gts, valid)
            if count:
                n_valid[obj] = n_valid.get(obj, 0) + int(valid.sum())
                tps[obj] = tps.get(obj, 0) + tp
            fp_all += fp
    total, tp_all = sum(n_valid.values()), sum(tps.values())
    return {
        "iou_threshold": DET_IOU,
        "min_visib": min_visib,
        "recall": tp_all / total if total else None,
        "true_positives": tp_all,
        "targets": total,
        "false_positives": fp_all,
        "images": len(images),
        "false_positives_per_image": fp_all / len(images) if images else None,
        "per_object": {
            str(o): {"n_targets": n_valid[o], "recall": tps[o] / n_valid[o] if n_valid[o] else None}
            for o in sorted(n_valid)
        },
    }
