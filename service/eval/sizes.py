"""Scores of estimated object sizes (NOCS / category-level poses): 3D IoU at 50% and 75% of
the estimated box against the true one, and the scale error.

Pure functions over the dataset's ground truth and the estimates; ``box_iou_3d`` does the
geometry. A target is a BOP target (its ``inst_count`` most visible instances); a target whose
object got no sized estimate counts as IoU 0.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from service.eval.bop_io import GtInstance, Target
from service.geometry.box_iou import box_iou_3d

__all__ = ["SizedPose", "size_scores"]

IOU_THRESHOLDS = (0.5, 0.75)


@dataclass(frozen=True)
class SizedPose:
    """One estimate with its size: camera-from-object pose (t in mm), box side lengths in mm."""

    obj_id: int
    confidence: float
    R: np.ndarray
    t_mm: np.ndarray
    size_mm: np.ndarray


def _box(info: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    lo = np.array([info[k] for k in ("min_x", "min_y", "min_z")], dtype=np.float64)
    size = np.array([info[k] for k in ("size_x", "size_y", "size_z")], dtype=np.float64)
    return lo + size / 2, size


def size_scores(
    targets: Sequence[Target],
    gts: Mapping[tuple[int, int], Sequence[GtInstance]],
    poses: Mapping[tuple[int, int], Sequence[SizedPose]],
    models_info: Mapping[int, Mapping[str, Any]],
) -> dict[str, Any] | None:
    """``{targets, iou50, iou75, median_scale_error, matched}`` or None when no estimate has a
    size. Each target instance takes the most confident unused estimate of its object (boxes
    are about the object's box centre, ``R c_box + t``); the scale error of a match is
    ``|(V_est / V_true)^(1/3) - 1|``."""
    if not any(poses.values()):
        return None
    ious: list[float] = []
    scale_errors: list[float] = []
    for t in targets:
        img = (t.scene_id, t.im_id)
        mine = sorted(
            (g for g in gts.get(img, ()) if g.obj_id == t.obj_id), key=lambda g: -g.visib_fract
        )[: t.inst_count]
        ests = sorted(
            (p for p in poses.get(img, ()) if p.obj_id == t.obj_id), key=lambda p: -p.confidence
        )
        centre, size = _box(models_info[t.obj_id])
        for i, g in enumerate(mine):
            if i >= len(ests):
                ious.append(0.0)
                continue
            e = ests[i]
            ious.append(
                box_iou_3d(
                    e.R,
                    e.R @ centre + e.t_mm,
                    e.size_mm,
                    g.R_cam_from_obj,
                    g.R_cam_from_obj @ centre + g.t_cam_from_obj_mm,
                    size,
                )
            )
            ratio = float(np.prod(e.size_mm) / np.prod(size)) ** (1.0 / 3.0)
            scale_errors.append(abs(ratio - 1.0))
    n = len(ious)
    out: dict[str, Any] = {"targets": n, "matched": len(scale_errors)}
    for th in IOU_THRESHOLDS:
        out[f"iou{round(th * 100)}"] = float(np.mean(np.array(ious) >= th)) if n else None
    out["median_scale_error"] = float(np.median(scale_errors)) if scale_errors else None
    return out
