"""Pose errors of every kept estimate against every ground truth of its object in its image.

For each target (scene, image, object) the estimates of that object in that image are sorted by
score and the top ``inst_count`` are kept (BOP 2019, ``n_top = -1``); estimates of objects or
images outside the targets are ignored. Each kept estimate gets, w.r.t. each gt instance of the
same object: MSSD (mm), MSPD (px), ADD(-S) (mm; ADD-S when models_info declares symmetries), the
2D projection error (px), the rotation error (deg), the translation error (cm), the IoU of the
projected model boxes, and with depth images VSD for each tau. Model points are the vertices of
the dataset's models (models_eval when present, as BOP does).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from service.errors import InputError
from service.eval.bop_io import BopDataset, GtInstance, ResultRow, Target
from service.eval.matching import box_iou, score_order
from service.eval.render_depth import render_depth
from service.geometry import metrics
from service.geometry.symmetries import SymmetryTransform, has_symmetries, symmetry_transformations

__all__ = ["ImageObjectErrors", "compute_errors", "VSD_TAUS", "VSD_DELTA_MM"]

VSD_TAUS = tuple(float(x) for x in np.arange(0.05, 0.51, 0.05))
VSD_DELTA_MM = 15.0
ERROR_NAMES = ("mssd", "mspd", "add", "proj", "re_deg", "te_cm", "box_iou")


@dataclass
class ImageObjectErrors:
    """Errors of one target (scene, image, object); E kept estimates, G gts of the object."""

    scene_id: int
    im_id: int
    obj_id: int
    inst_count: int
    image_width: int
    scores: NDArray[np.float64]  # (E,)
    gt_visib: NDArray[np.float64]  # (G,)
    errors: dict[str, NDArray[np.float64]] = field(default_factory=dict)  # name -> (E, G)
    vsd: NDArray[np.float64] | None = None  # (E, G, len(VSD_TAUS)) or None without depth


@dataclass
class _ObjectData:
    pts_mm: NDArray[np.float64]
    faces: NDArray[np.int64]
    tree: cKDTree
    syms: list[SymmetryTransform]
    symmetric: bool
    diameter_mm: float


def _projected_box(
    pts_cam: NDArray[np.float64], K: NDArray[np.float64], width: int, height: int
) -> tuple[float, float, float, float]:
    front = pts_cam[pts_cam[:, 2] > 1e-6]
    if len(front) == 0:
        return (0.0, 0.0, 0.0, 0.0)
    uv = front @ K.T
    uv = uv[:, :2] / uv[:, 2:3]
    x0, y0 = np.clip(uv.min(axis=0), 0, [width - 1, height - 1])
    x1, y1 = np.clip(uv.max(axis=0), 0, [width - 1, height - 1])
    return (float(x0), float(y0), float(x1 - x0), float(y1 - y0))


def _spheres_overlap(radius: float, t_a: NDArray[np.float64], t_b: NDArray[np.float64]) -> bool:
    # BOP's shortcut for VSD (misc.overlapping_sphere_projections): far-apart poses get error 1.
    if t_a[2] <= 0 or t_b[2] <= 0:
        return False
    d = np.linalg.norm(t_a[:2] / t_a[2] - t_b[:2] / t_b[2])
    return bool(d < radius * (1.0 / t_a[2] + 1.0 / t_b[2]))


def compute_errors(
    ds: BopDataset,
    targets: Sequence[Target],
    rows: Sequence[ResultRow],
    *,
    with_vsd: bool = True,
    max_sym_disc_step: float = 0.01,
    progress: Callable[[int, int], None] | None = None,
) -> list[ImageObjectErrors]:
    """Errors for every target; ``progress(done_images, total_images)`` is called per image."""
    by_image: dict[tuple[int, int], dict[int, int]] = {}
    for t in targets:
        by_image.setdefault((t.scene_id, t.im_id), {})[t.obj_id] = t.inst_count
    ests: dict[tuple[int, int, int], list[ResultRow]] = {}
    for r in rows:
        ests.setdefault((r.scene_id, r.im_id, r.obj_id), []).append(r)
    objects: dict[int, _ObjectData] = {}
    widths: dict[int, tuple[int, int]] = {}
    out: list[ImageObjectErrors] = []
    for n_done, ((scene_id, im_id), objs) in enumerate(sorted(by_image.items()), start=1):
        if scene_id not in widths:
            widths[scene_id] = ds.image_size(scene_id, im_id)
        width, height = widths[scene_id]
        K = ds.K(scene_id, im_id)
        gts = ds.gt(scene_id, im_id)
        depth = ds.depth_mm(scene_id, im_id) if with_vsd else None
        for obj_id, inst_count in sorted(objs.items()):
            if obj_id not in objects:
                if obj_id not in ds.models_info:
                    raise InputError(f"object {obj_id} has no entry in models_info.json")
                mesh = ds.model(obj_id)
                info = ds.models_info[obj_id]
                objects[obj_id] = _ObjectData(
                    mesh.vertices_mm,
                    mesh.faces,
                    cKDTree(mesh.vertices_mm),
                    symmetry_transformations(info, max_sym_disc_step),
                    has_symmetries(info),
                    float(info["diameter"]),
                )
            od = objects[obj_id]
            cand = ests.get((scene_id, im_id, obj_id), [])
            kept = [cand[i] for i in score_order([r.score for r in cand], inst_count)]
            obj_gts = [g for g in gts if g.obj_id == obj_id]
            out.append(
                _errors_one(
                    scene_id, im_id, obj_id, inst_count, width, height, K, kept, obj_gts, od, depth
                )
            )
        if progress is not None:
            progress(n_done, len(by_image))
    return out


def _errors_one(
    scene_id: int,
    im_id: int,
    obj_id: int,
    inst_count: int,
    width: int,
    height: int,
    K: NDArray[np.float64],
    kept: list[ResultRow],
    gts: list[GtInstance],
    od: _ObjectData,
    depth: NDArray[np.float64] | None,
) -> ImageObjectErrors:
    E, G = len(kept), len(gts)
    errs = {name: np.full((E, G), np.nan) for name in ERROR_NAMES}
    vsd = np.ones((E, G, len(VSD_TAUS))) if depth is not None else None
    gt_boxes = [
        _projected_box(od.pts_mm @ g.R_cam_from_obj.T + g.t_cam_from_obj_mm, K, width, height)
        for g in gts
    ]
    gt_renders: dict[int, NDArray[np.float32]] = {}
    for i, r in enumerate(kept):
        R_e, t_e = r.R_cam_from_obj, r.t_cam_from_obj_mm
        est_box = _projected_box(od.pts_mm @ R_e.T + t_e, K, width, height)
        est_render = None
        for j, g in enumerate(gts):
            R_g, t_g = g.R_cam_from_obj, g.t_cam_from_obj_mm
            errs["mssd"][i, j] = metrics.mssd(R_e, t_e, R_g, t_g, od.pts_mm, od.syms)
            errs["mspd"][i, j] = metrics.mspd(R_e, t_e, R_g, t_g, od.pts_mm, K, od.syms)
            errs["add"][i, j] = metrics.add_or_adds(
                R_e, t_e, R_g, t_g, od.pts_mm, od.symmetric, tree=od.tree
            )
            errs["proj"][i, j] = metrics.projection_error_2d(R_e, t_e, R_g, t_g, od.pts_mm, K)
            errs["re_deg"][i, j] = metrics.rotation_error_deg(R_e, R_g)
            errs["te_cm"][i, j] = metrics.translation_error_cm(t_e, t_g)
            errs["box_iou"][i, j] = box_iou(est_box, gt_boxes[j])
            if vsd is not None and depth is not None:
                if not _spheres_overlap(0.5 * od.diameter_mm, t_e, t_g):
                    continue
                if est_render is None:
                    est_render = render_depth(od.pts_mm, od.faces, K, R_e, t_e, width, height)
                if j not in gt_renders:
                    gt_renders[j] = render_depth(od.pts_mm, od.faces, K, R_g, t_g, width, height)
                vsd[i, j] = metrics.vsd(
                    est_render,
                    gt_renders[j],
                    depth,
                    VSD_DELTA_MM,
                    VSD_TAUS,
                    True,
                    od.diameter_mm,
                    "step",
                    K=K,
                )
    return ImageObjectErrors(
        scene_id=scene_id,
        im_id=im_id,
        obj_id=obj_id,
        inst_count=inst_count,
        image_width=width,
        scores=np.array([r.score for r in kept], dtype=np.float64),
        gt_visib=np.array([g.visib_fract for g in gts], dtype=np.float64),
        errors=errs,
        vsd=vsd,
    )
