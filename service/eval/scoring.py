"""Scores from per-target errors: BOP 2019 average recalls, classic per-object metrics, detection.

Rules (see docs/evaluation.md for sources):

- Valid ground truths follow ``bop_toolkit``'s BOP 2019 evaluation (``eval_bop19_pose.py``
  sets ``visib_gt_min = -1``): for each target (image, object, ``inst_count``) the
  ``inst_count`` most visible gt instances of the object are valid, whatever their
  ``visib_fract`` (ties keep the gt order); the others are not required and cannot be matched
  by a pose. The number of targets of an object is its number of valid gt instances, so a
  target listed in the targets file counts even when its gt is less than 10% visible. Without a
  targets file, ``bop_io.targets_from_gt`` makes one target per (image, object) counting the
  instances with ``visib_fract >= 0.1``, as the BOP 2019 targets files were made.
- BOP 2019 recall under an error threshold: greedy matching (``matching.match_greedy``) of the
  top ``inst_count`` estimates; recall = matched valid gts / valid gts, pooled over all targets
  (BOP's ``scores["recall"]``). AR_MSSD averages it over thresholds 0.05..0.5 x diameter, AR_MSPD
  over 5..50 px x (image width / 640), AR_VSD over tau in 0.05..0.5 and thresholds 0.05..0.5.
  AR is the mean of the three; without depth images only MSSD and MSPD are available and AR is
  reported as their mean, flagged ``"vsd_available": false``.
- Classic metrics (ADD(-S) < 0.1 d, ADD(-S) AUC 0..10 cm, 2D projection < 5 px, 5 deg 5 cm): each
  valid gt gets the errors of the estimate matched to it by the same greedy walk on ADD(-S) under
  the loosest threshold of interest, max(10 cm, 0.1 d) (so a confident estimate of another
  instance cannot take it); a gt left without an estimate has error +inf. Accuracy is the fraction
  of valid gts under the threshold; the AUC is ``metrics.auc_add`` over those errors.
- Detection: an estimate's box is the bounding box of its projected model points; greedy by score,
  it matches the free gt of its object with the highest IoU of projected model boxes (gt pose),
  when that IoU is >= 0.5. Matched to a valid gt: true positive; to a gt that is not valid:
  ignored; unmatched: false positive. Precision = TP / (TP + FP), recall = TP / valid gts.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from service.eval.errors import VSD_TAUS, ImageObjectErrors
from service.eval.matching import count_box_matches, match_greedy, score_order
from service.geometry.metrics import auc_add
from service.geometry.symmetries import has_symmetries

__all__ = [
    "score_errors",
    "valid_gts",
    "VISIB_GT_MIN",
    "MSSD_THS",
    "MSPD_THS_PX",
    "VSD_THS",
    "CURVE_THRESHOLDS_MM",
]

VISIB_GT_MIN = 0.1
MSSD_THS = tuple(float(x) for x in np.arange(0.05, 0.51, 0.05))  # x diameter
MSPD_THS_PX = tuple(float(x) for x in np.arange(5, 51, 5))  # x width / 640
VSD_THS = tuple(float(x) for x in np.arange(0.05, 0.51, 0.05))
ADD_TH_FRACTION = 0.1
AUC_MAX_MM = 100.0
PROJ_TH_PX = 5.0
OCCLUDED_VISIB = 0.5  # targets below this visible fraction count as heavily occluded
RE_TH_DEG, TE_TH_CM = 5.0, 5.0
DET_IOU = 0.5
CURVE_THRESHOLDS_MM = tuple(float(x) for x in np.linspace(0.0, AUC_MAX_MM, 101))


def valid_gts(gt_visib: np.ndarray, inst_count: int) -> np.ndarray:
    """(G,) bool: the ``inst_count`` most visible gts (bop_toolkit, ``visib_gt_min = -1``)."""
    visib = np.asarray(gt_visib, dtype=np.float64).reshape(-1)
    valid = np.zeros(visib.size, dtype=bool)
    valid[np.argsort(-visib, kind="stable")[: max(0, inst_count)]] = True
    return valid


def _tp_count(e: ImageObjectErrors, err: np.ndarray, th: float, valid: np.ndarray) -> int:
    # As bop_toolkit's match_poses: only valid gts can be matched at all.
    return int(np.count_nonzero(match_greedy(err, e.scores, th, valid, e.inst_count) >= 0))


def _bop_recalls(
    errs: Sequence[ImageObjectErrors], diam: Mapping[int, float]
) -> dict[str, dict[int, np.ndarray]]:
    """Per object, matched valid gt counts per threshold: {'mssd': {obj: (10,)}, ...}."""
    out: dict[str, dict[int, np.ndarray]] = {"mssd": {}, "mspd": {}, "vsd": {}}
    for e in errs:
        valid = valid_gts(e.gt_visib, e.inst_count)
        d = diam[e.obj_id]
        mssd = np.array([_tp_count(e, e.errors["mssd"], th * d, valid) for th in MSSD_THS])
        scale = e.image_width / 640.0
        mspd = np.array([_tp_count(e, e.errors["mspd"], th * scale, valid) for th in MSPD_THS_PX])
        for key, val in (("mssd", mssd), ("mspd", mspd)):
            out[key][e.obj_id] = out[key].get(e.obj_id, 0) + val
        if e.vsd is not None:
            v = np.array(
                [
                    [_tp_count(e, e.vsd[:, :, k], th, valid) for th in VSD_THS]
                    for k in range(len(VSD_TAUS))
                ]
            ).reshape(-1)
            out["vsd"][e.obj_id] = out["vsd"].get(e.obj_id, 0) + v
    return out


def _classic_errors(e: ImageObjectErrors, max_add_mm: float) -> dict[str, np.ndarray]:
    """Per valid gt: the errors of its assigned estimate (inf when none)."""
    valid = valid_gts(e.gt_visib, e.inst_count)
    G = len(valid)
    res = {k: np.full(G, np.inf) for k in ("add", "proj", "re_deg", "te_cm")}
    if len(e.scores) and G:
        add = np.where(np.isnan(e.errors["add"]), np.inf, e.errors["add"])
        assign = match_greedy(add, e.scores, max_add_mm, valid, e.inst_count)
        for i, g in enumerate(assign):
            if g >= 0:
                for k in res:
                    res[k][g] = e.errors[k][i, g]
    return {k: v[valid] for k, v in res.items()}


def _detections(e: ImageObjectErrors) -> tuple[int, int]:
    """(true positives, false positives) of one target under the box-IoU rule."""
    valid = valid_gts(e.gt_visib, e.inst_count)
    order = score_order(e.scores, e.inst_count)
    return count_box_matches(e.errors["box_iou"], order, valid, DET_IOU)


def _ratio(a: float, b: float) -> float | None:
    return float(a) / float(b) if b > 0 else None


def score_errors(
    errs: Sequence[ImageObjectErrors], models_info: Mapping[int, Mapping[str, Any]]
) -> dict[str, Any]:
    """All scores as a JSON-ready dict (keys: bop19, per_object, mean_over_objects, detection,
    curves, counts). Recalls and accuracies are fractions in 0..1; None where undefined."""
    diam = {o: float(models_info[o]["diameter"]) for o in {e.obj_id for e in errs}}
    obj_ids = sorted(diam)
    n_valid = {o: 0 for o in obj_ids}
    for e in errs:
        n_valid[e.obj_id] += int(np.sum(valid_gts(e.gt_visib, e.inst_count)))
    total_valid = sum(n_valid.values())
    vsd_available = bool(errs) and all(e.vsd is not None for e in errs)
    tps = _bop_recalls(errs, diam)

    bop: dict[str, Any] = {"vsd_available": vsd_available, "recalls": {}}
    for key in ("mssd", "mspd") + (("vsd",) if vsd_available else ()):
        pooled = sum((tps[key][o] for o in obj_ids), np.zeros(1)) if obj_ids else np.zeros(1)
        rec = pooled / total_valid if total_valid else np.zeros_like(pooled)
        bop["recalls"][key] = [float(x) for x in rec]
        bop[f"AR_{key.upper()}"] = float(np.mean(rec)) if total_valid else None
    ars = [bop[f"AR_{k.upper()}"] for k in bop["recalls"]]
    bop["AR"] = float(np.mean(ars)) if ars and None not in ars else None
    if not vsd_available:
        bop["AR_VSD"] = None

    classic: dict[int, dict[str, np.ndarray]] = {o: {} for o in obj_ids}
    det = {o: [0, 0] for o in obj_ids}
    occluded: list[tuple[np.ndarray, np.ndarray]] = []  # (ADD / diameter, visib) per target
    for e in errs:
        ce = _classic_errors(e, max(AUC_MAX_MM, ADD_TH_FRACTION * diam[e.obj_id]))
        for k, v in ce.items():
            classic[e.obj_id][k] = np.concatenate([classic[e.obj_id].get(k, np.zeros(0)), v])
        visib = np.asarray(e.gt_visib, dtype=np.float64).reshape(-1)
        occluded.append((ce["add"] / diam[e.obj_id], visib[valid_gts(visib, e.inst_count)]))
        tp, fp = _detections(e)
        det[e.obj_id][0] += tp
        det[e.obj_id][1] += fp

    per_object: dict[str, dict[str, Any]] = {}
    curves: dict[str, dict[str, list[float]]] = {}
    for o in obj_ids:
        c = {k: classic[o].get(k, np.zeros(0)) for k in ("add", "proj", "re_deg", "te_cm")}
        n = n_valid[o]
        row: dict[str, Any] = {
            "n_targets": n,
            "symmetric": has_symmetries(models_info[o]),
            "diameter_mm": diam[o],
            "ADD(-S)_0.1d": _ratio(int(np.sum(c["add"] < ADD_TH_FRACTION * diam[o])), n),
            "ADD(-S)_AUC": auc_add(c["add"], AUC_MAX_MM) if n else None,
            "proj_5px": _ratio(int(np.sum(c["proj"] < PROJ_TH_PX)), n),
            "5deg5cm": _ratio(int(np.sum((c["re_deg"] < RE_TH_DEG) & (c["te_cm"] < TE_TH_CM))), n),
            "det_precision": _ratio(det[o][0], det[o][0] + det[o][1]),
            "det_recall": _ratio(det[o][0], n),
        }
        for key in bop["recalls"]:
            row[f"AR_{key.upper()}"] = float(np.mean(tps[key][o])) / n if n else None
        per_object[str(o)] = row
        curves[str(o)] = {
            "thresholds_mm": list(CURVE_THRESHOLDS_MM),
            "accuracy": [
                float(np.sum(c["add"] <= t) / n) if n else 0.0 for t in CURVE_THRESHOLDS_MM
            ],
        }

    metric_keys = [
        k
        for k in next(iter(per_object.values()), {})
        if k not in ("n_targets", "symmetric", "diameter_mm")
    ]
    mean_row = {}
    for k in metric_keys:
        vals = [r[k] for r in per_object.values() if r[k] is not None]
        mean_row[k] = float(np.mean(vals)) if vals else None
    rel_add = np.concatenate([a for a, _ in occluded]) if occluded else np.zeros(0)
    visib_all = np.concatenate([v for _, v in occluded]) if occluded else np.zeros(0)
    by_visibility = {}
    for label, sel in (
        ("visib<0.5", visib_all < OCCLUDED_VISIB),
        ("visib>=0.5", visib_all >= OCCLUDED_VISIB),
    ):
        n_sel = int(np.sum(sel))
        by_visibility[label] = {
            "n_targets": n_sel,
            "ADD(-S)_0.1d": _ratio(int(np.sum(rel_add[sel] < ADD_TH_FRACTION)), n_sel),
        }
    tp_all = sum(d[0] for d in det.values())
    fp_all = sum(d[1] for d in det.values())
    return {
        "counts": {
            "targets": total_valid,
            "images": len({(e.scene_id, e.im_id) for e in errs}),
            "estimates": int(sum(len(e.scores) for e in errs)),
            "gt_instances": int(sum(len(e.gt_visib) for e in errs)),
        },
        "bop19": bop,
        "per_object": per_object,
        "mean_over_objects": mean_row,
        "detection": {
            "iou_threshold": DET_IOU,
            "true_positives": tp_all,
            "false_positives": fp_all,
            "precision": _ratio(tp_all, tp_all + fp_all),
            "recall": _ratio(tp_all, total_valid),
        },
        # ADD(-S) < 0.1 d pooled over the targets of heavily occluded instances and the rest
        "by_visibility": by_visibility,
        "curves": curves,
    }
