"""Pose-error metrics: ADD, ADD-S, ADD(-S) AUC, 2D projection, n-degree m-cm, MSSD, MSPD, VSD.

Conventions (BOP): a pose maps object to camera coordinates, ``x_cam = R x_obj + t``; rotations are
float (3, 3) camera-from-object matrices, translations (3,) in **mm**, model points ``pts_mm``
(N, 3) in the object frame in mm, ``K`` the (3, 3) pinhole intrinsics in pixels. Every function is
pure numpy/scipy: arrays in, a float out. The definitions follow the BOP toolkit's
``bop_toolkit_lib/pose_error.py`` (function names in brackets); the aliases ``adi``, ``re``,
``te``, ``proj`` at the bottom carry BOP's names.

Sources:
- ADD / ADD-S (ADI): Hinterstoisser et al., "Model based training, detection and pose estimation of
  texture-less 3D objects in heavily cluttered scenes", ACCV 2012.
- ADD(-S) AUC: Xiang et al., "PoseCNN", RSS 2018 (YCB-Video toolbox ``VOCap``).
- 2D projection: Brachmann et al., "Uncertainty-driven 6D pose estimation of objects and scenes
  from a single RGB image", CVPR 2016.
- n-degree m-cm: Shotton et al., "Scene coordinate regression forests", CVPR 2013.
- MSSD, MSPD, VSD: Hodan et al., "BOP Challenge 2020 on 6D object localization", ECCVW 2020 /
  bop.felk.cvut.cz/challenges/bop-challenge-2019; VSD: Hodan et al., ECCVW 2016 and ECCV 2018.
"""

from __future__ import annotations

import hashlib
import math
import threading
from collections import OrderedDict
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from service.errors import ShapeError
from service.geometry._guards import as_intrinsics, as_matrix, as_points, as_vector
from service.geometry.symmetries import SymmetryTransform, stack_symmetries

__all__ = [
    "add",
    "add_s",
    "add_or_adds",
    "model_tree",
    "auc_add",
    "projection_error_2d",
    "rotation_error_deg",
    "translation_error_cm",
    "mssd",
    "mspd",
    "vsd",
    "depth_to_distance",
    "adi",
    "re",
    "te",
    "proj",
]

Array = NDArray[np.float64]

# Rows of (syms x points) handled at once by MSSD/MSPD: bounds the temporary to ~50 MB.
_CHUNK_ELEMS = 2_000_000


def _pose(R: ArrayLike, t: ArrayLike, name: str) -> tuple[Array, Array]:
    return as_matrix(R, (3, 3), f"R_{name}"), as_vector(t, 3, f"t_{name}_mm")


def _transform(pts: Array, R: Array, t: Array) -> Array:
    return pts @ R.T + t


def _project(pts_cam: Array, K: Array) -> Array:
    """Pinhole projection of camera-frame points (..., 3) to pixels (..., 2)."""
    uvw = pts_cam @ K.T
    return uvw[..., :2] / uvw[..., 2:3]


def add(
    R_est: ArrayLike, t_est: ArrayLike, R_gt: ArrayLike, t_gt: ArrayLike, pts_mm: ArrayLike
) -> float:
    """ADD: mean distance between model points in the estimated and the true pose, in mm.

    ``e = mean_i || (R_est x_i + t_est) - (R_gt x_i + t_gt) ||`` over ``pts_mm`` (N, 3), mm
    (bop_toolkit ``pose_error.add``; Hinterstoisser et al. 2012). Correct when ``e < 0.1 d``.
    """
    Re, te_ = _pose(R_est, t_est, "est")
    Rg, tg = _pose(R_gt, t_gt, "gt")
    pts = as_points(pts_mm, 3, "pts_mm")
    d = _transform(pts, Re, te_) - _transform(pts, Rg, tg)
    return float(np.sqrt(np.einsum("ij,ij->i", d, d)).mean())


_TREES: OrderedDict[tuple[int, bytes], cKDTree] = OrderedDict()
_TREES_LOCK = threading.Lock()
_TREES_MAX = 16


def model_tree(pts_mm: ArrayLike) -> cKDTree:
    """A KD-tree over model points (N, 3) mm, cached (LRU, 16 models) by a digest of their bytes."""
    pts = np.ascontiguousarray(as_points(pts_mm, 3, "pts_mm"))
    key = (len(pts), hashlib.blake2b(pts.tobytes(), digest_size=16).digest())
    with _TREES_LOCK:
        tree = _TREES.get(key)
        if tree is not None:
            _TREES.move_to_end(key)
            return tree
    tree = cKDTree(pts)
    with _TREES_LOCK:
        _TREES[key] = tree
        while len(_TREES) > _TREES_MAX:
            _TREES.popitem(last=False)
    return tree


def add_s(
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    pts_mm: ArrayLike,
    *,
    tree: cKDTree | None = None,
) -> float:
    """ADD-S (ADI): mean distance from each true-pose point to the nearest estimated-pose point, mm.

    ``e = mean_i min_j || (R_gt x_i + t_gt) - (R_est x_j + t_est) ||``
    (bop_toolkit ``pose_error.adi``; Hinterstoisser et al. 2012). Distances are invariant under a
    common rigid motion, so the nearest-neighbour query runs in the object frame: the true-pose
    points are mapped by ``R_est^T (. - t_est)`` and looked up in a KD-tree over ``pts_mm`` itself.
    That tree depends only on the model: callers that score many poses may pass ``tree =
    cKDTree(pts_mm)``; without it the tree comes from :func:`model_tree`, a small cache keyed by
    the points' content (so mutating the array is safe).
    """
    Re, te_ = _pose(R_est, t_est, "est")
    Rg, tg = _pose(R_gt, t_gt, "gt")
    pts = as_points(pts_mm, 3, "pts_mm")
    if tree is None:
        tree = model_tree(pts)
    elif tree.n != len(pts) or tree.m != 3:
        raise ShapeError("tree must be built over pts_mm", field="tree")
    # x_gt in the estimated object's frame: R_est^T (R_gt x + t_gt - t_est).
    R_rel = Re.T @ Rg
    t_rel = Re.T @ (tg - te_)
    dists, _ = tree.query(_transform(pts, R_rel, t_rel), k=1)
    return float(np.mean(dists))


def add_or_adds(
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    pts_mm: ArrayLike,
    symmetric: bool,
    *,
    tree: cKDTree | None = None,
) -> float:
    """ADD(-S): ADD-S for a symmetric object, ADD otherwise (mm), as in PoseCNN's ADD(-S)."""
    if symmetric:
        return add_s(R_est, t_est, R_gt, t_gt, pts_mm, tree=tree)
    return add(R_est, t_est, R_gt, t_gt, pts_mm)


def auc_add(errors_mm: ArrayLike, max_threshold_mm: float = 100.0) -> float:
    """Area under the accuracy-threshold curve of ADD(-S) errors, thresholds 0..max, in 0..1.

    ``errors_mm`` (N,): one error per ground-truth instance (``inf`` for a missed one). The
    accuracy at threshold ``t`` is the fraction of errors ``<= t``; the area over ``[0, max]`` is
    normalised by ``max``. Computed as the YCB-Video toolbox's ``VOCap`` (PoseCNN, RSS 2018): sort
    the errors below the maximum, take recall points ``[0, e_1..e_k, max]`` and accuracies
    ``[0, 1/N..k/N, k/N]``, and sum ``(r_i - r_{i-1}) * a_i``; this exceeds the exact area of the
    step curve by ``e_k / (N max) <= 1/N``. An empty input gives 0.
    """
    e = np.asarray(errors_mm, dtype=np.float64).reshape(-1)
    if not max_threshold_mm > 0:
        raise ShapeError("max_threshold_mm must be > 0", field="max_threshold_mm")
    n = e.size
    if n == 0:
        return 0.0
    e = np.where(np.isnan(e), np.inf, e)
    kept = np.sort(e[e <= max_threshold_mm])
    if kept.size == 0:
        return 0.0
    rec = np.concatenate(([0.0], kept, [max_threshold_mm]))
    acc_kept = np.arange(1, kept.size + 1, dtype=np.float64) / n
    prec = np.concatenate(([0.0], acc_kept, [acc_kept[-1]]))
    idx = np.nonzero(rec[1:] != rec[:-1])[0] + 1
    return float(np.sum((rec[idx] - rec[idx - 1]) * prec[idx]) / max_threshold_mm)


def projection_error_2d(
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    pts_mm: ArrayLike,
    K: ArrayLike,
) -> float:
    """2D projection error: mean pixel distance between the projected model points, in px.

    ``e = mean_i || pi(K, R_est x_i + t_est) - pi(K, R_gt x_i + t_gt) ||``
    (bop_toolkit ``pose_error.proj``; Brachmann et al. 2016). Correct when ``e < 5 px``.
    """
    Re, te_ = _pose(R_est, t_est, "est")
    Rg, tg = _pose(R_gt, t_gt, "gt")
    pts = as_points(pts_mm, 3, "pts_mm")
    Kp = as_intrinsics(K)
    d = _project(_transform(pts, Re, te_), Kp) - _project(_transform(pts, Rg, tg), Kp)
    return float(np.sqrt(np.einsum("ij,ij->i", d, d)).mean())


def rotation_error_deg(R_est: ArrayLike, R_gt: ArrayLike) -> float:
    """Angle of ``R_est R_gt^T`` in degrees, 0..180 (bop_toolkit ``pose_error.re``).

    ``e = arccos((trace(R_est R_gt^-1) - 1) / 2)``, the cosine clipped to [-1, 1].
    """
    Re = as_matrix(R_est, (3, 3), "R_est")
    Rg = as_matrix(R_gt, (3, 3), "R_gt")
    cos = 0.5 * (float(np.trace(Re @ np.linalg.inv(Rg))) - 1.0)
    return math.degrees(math.acos(min(1.0, max(-1.0, cos))))


def translation_error_cm(t_est_mm: ArrayLike, t_gt_mm: ArrayLike) -> float:
    """``|| t_est - t_gt ||`` in **cm** from translations in mm (bop_toolkit ``te`` / 10).

    With :func:`rotation_error_deg`, the n-degree m-cm criterion (e.g. 5 deg 5 cm) is
    ``re < n and te < m``.
    """
    a = as_vector(t_est_mm, 3, "t_est_mm")
    b = as_vector(t_gt_mm, 3, "t_gt_mm")
    return float(np.linalg.norm(a - b)) / 10.0


def _sym_gt_poses(
    R_gt: Array, t_gt: Array, syms: Sequence[SymmetryTransform]
) -> tuple[Array, Array]:
    # Pose of the ground truth composed with each symmetry: R_gt R_s, R_gt t_s + t_gt.
    R_s, t_s = stack_symmetries(list(syms))
    return np.einsum("ij,sjk->sik", R_gt, R_s), t_s @ R_gt.T + t_gt


def _min_over_syms_of_max(
    est: Array, pts: Array, R_sym_gt: Array, t_sym_gt: Array, K: Array | None
) -> float:
    n = max(1, _CHUNK_ELEMS // max(1, len(pts)))
    best = math.inf
    for s0 in range(0, len(R_sym_gt), n):
        cam = np.einsum("nj,sij->sni", pts, R_sym_gt[s0 : s0 + n]) + t_sym_gt[s0 : s0 + n, None, :]
        d = (_project(cam, K) if K is not None else cam) - est[None]
        best = min(best, float(np.sqrt(np.einsum("snk,snk->sn", d, d).max(axis=1)).min()))
    return best


def mssd(
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    pts_mm: ArrayLike,
    syms: Sequence[SymmetryTransform],
) -> float:
    """MSSD: Maximum Symmetry-Aware Surface Distance, in mm.

    ``e = min_{S in syms} max_i || (R_est x_i + t_est) - (R_gt S x_i + t_gt) ||`` where
    ``S x = R_s x + t_s`` runs over :func:`~service.geometry.symmetries.symmetry_transformations`
    (identity included) and ``x_i`` over the model vertices (BOP uses the ``models_eval`` vertices)
    (bop_toolkit ``pose_error.mssd``). BOP 2019 thresholds: 0.05..0.5 of the diameter.
    """
    Re, te_ = _pose(R_est, t_est, "est")
    Rg, tg = _pose(R_gt, t_gt, "gt")
    pts = as_points(pts_mm, 3, "pts_mm")
    R_sg, t_sg = _sym_gt_poses(Rg, tg, syms)
    return _min_over_syms_of_max(_transform(pts, Re, te_), pts, R_sg, t_sg, None)


def mspd(
    R_est: ArrayLike,
    t_est: ArrayLike,
    R_gt: ArrayLike,
    t_gt: ArrayLike,
    pts_mm: ArrayLike,
    K: ArrayLike,
    syms: Sequence[SymmetryTransform],
) -> float:
    """MSPD: Maximum Symmetry-Aware Projection Distance, in px.

    ``e = min_{S in syms} max_i || pi(K, R_est x_i + t_est) - pi(K, R_gt S x_i + t_gt) ||``
    (bop_toolkit ``pose_error.mspd``). BOP 2019 thresholds: 5..50 px times ``width / 640``.
    """
    Re, te_ = _pose(R_est, t_est, "est")
    Rg, tg = _pose(R_gt, t_gt, "gt")
    pts = as_points(pts_mm, 3, "pts_mm")
    Kp = as_intrinsics(K)
    R_sg, t_sg = _sym_gt_poses(Rg, tg, syms)
    return _min_over_syms_of_max(_project(_transform(pts, Re, te_), Kp), pts, R_sg, t_sg, Kp)


def depth_to_distance(depth_mm: ArrayLike, K: ArrayLike) -> Array:
    """Distance from the camera centre (H, W) mm of each pixel's 3D point, from a depth map (H, W)
    mm (0 = no depth stays 0); pixel (u, v) has its centre at integer coordinates
    (bop_toolkit ``misc.depth_im_to_dist_im_fast``)."""
    d = np.asarray(depth_mm, dtype=np.float64)
    if d.ndim != 2:
        raise ShapeError(f"depth_mm must be (H, W), got {d.shape}", field="depth_mm")
    Kp = as_intrinsics(K)
    h, w = d.shape
    xs = (np.arange(w, dtype=np.float64) - Kp[0, 2]) / Kp[0, 0]
    ys = (np.arange(h, dtype=np.float64) - Kp[1, 2]) / Kp[1, 1]
    return d * np.sqrt(1.0 + xs[None, :] ** 2 + ys[:, None] ** 2)


def _visib_mask(d_test: Array, d_model: Array, delta: float) -> NDArray[np.bool_]:
    # BOP19 visibility: visible where the model is in front of the measured surface (within
    # delta) or where the sensor has no depth (bop_toolkit visibility._estimate_visib_mask, bop19).
    return ((d_model - d_test <= delta) | (d_test == 0)) & (d_model > 0)


def vsd(
    depth_est_render: ArrayLike,
    depth_gt_render: ArrayLike,
    depth_test: ArrayLike,
    delta_mm: float,
    taus: Sequence[float],
    normalized_by_diameter: bool,
    diameter_mm: float,
    cost_type: str = "step",
    *,
    K: ArrayLike | None = None,
) -> list[float]:
    """VSD: Visible Surface Discrepancy, one error in 0..1 per misalignment tolerance ``tau``.

    Inputs are (H, W) maps in mm, 0 = no surface: the model rendered in the estimated pose
    (``depth_est_render``) and in the true pose (``depth_gt_render``), and the test image's depth
    (``depth_test``). With ``K`` the maps are first turned into distance-from-camera maps, exactly
    as the BOP toolkit does; without it depth is compared directly (equal on the optical axis,
    slightly smaller differences off it).

    Visibility (BOP 2019, bop_toolkit ``visibility.estimate_visib_mask_gt/est``, ``bop19``):
    ``V_gt = (d_gt - d_test <= delta or d_test == 0) and d_gt > 0``;
    ``V_est = ((d_est - d_test <= delta or d_test == 0) and d_est > 0) or (V_gt and d_est > 0)``.
    Then with ``dist = |d_gt - d_est|`` on ``V_gt & V_est`` (divided by ``diameter_mm`` when
    ``normalized_by_diameter``), cost ``c = dist >= tau`` ('step', BOP since 2017) or
    ``min(1, dist / tau)`` ('tlinear', ECCVW 2016):
    ``e = (sum c + |V_gt u V_est| - |V_gt n V_est|) / |V_gt u V_est|``, and 1 when the union is
    empty (bop_toolkit ``pose_error.vsd``). BOP 2019: delta 15 mm, tau 0.05..0.5 of the diameter,
    correct when ``e < th`` for th in 0.05..0.5.
    """
    est = np.asarray(depth_est_render, dtype=np.float64)
    gt = np.asarray(depth_gt_render, dtype=np.float64)
    test = np.asarray(depth_test, dtype=np.float64)
    if est.ndim != 2 or est.shape != gt.shape or est.shape != test.shape:
        raise ShapeError(
            f"depth maps must share one (H, W) shape, got {est.shape}, {gt.shape}, {test.shape}",
            field="depth_test",
        )
    if cost_type not in ("step", "tlinear"):
        raise ShapeError(f"unknown VSD cost_type {cost_type!r}", field="cost_type")
    # Every mask below needs a rendered surface, so the union of the two silhouettes' bounding
    # box holds all the work (exact, and ~10x faster on a full frame).
    rendered = (est > 0) | (gt > 0)
    if not rendered.any():
        return [1.0] * len(taus)
    rows = np.flatnonzero(rendered.any(axis=1))
    cols = np.flatnonzero(rendered.any(axis=0))
    win = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
    est, gt, test = est[win], gt[win], test[win]
    if K is not None:
        Kw = as_intrinsics(K).copy()
        Kw[0, 2] -= cols[0]
        Kw[1, 2] -= rows[0]
        est, gt, test = (depth_to_distance(x, Kw) for x in (est, gt, test))
    visib_gt = _visib_mask(test, gt, delta_mm)
    visib_est = _visib_mask(test, est, delta_mm) | (visib_gt & (est > 0))
    inter = visib_gt & visib_est
    union_count = int(np.count_nonzero(visib_gt | visib_est))
    if union_count == 0:
        return [1.0] * len(taus)
    comp_count = union_count - int(np.count_nonzero(inter))
    dists = np.abs(gt[inter] - est[inter])
    if normalized_by_diameter:
        dists = dists / float(diameter_mm)
    errors = []
    for tau in taus:
        costs = dists >= tau if cost_type == "step" else np.minimum(1.0, dists / tau)
        errors.append((float(np.sum(costs)) + comp_count) / union_count)
    return errors


# BOP toolkit names (pose_error.adi / re / te / proj); te stays in mm as in BOP.
adi = add_s
re = rotation_error_deg
proj = projection_error_2d


def te(t_est_mm: ArrayLike, t_gt_mm: ArrayLike) -> float:
    """``|| t_est - t_gt ||`` in mm (bop_toolkit ``pose_error.te``)."""
    return translation_error_cm(t_est_mm, t_gt_mm) * 10.0
