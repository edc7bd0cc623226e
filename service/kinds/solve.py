"""Pose kinds' solve steps: one crop's model outputs -> a pose.

Each step is ``solve(outputs, ctx) -> Solution`` where ``outputs`` are one crop's model outputs
with the batch and class axes already taken away, and ``ctx`` holds what the crop came from.
Confidences here are the pose's own (0..1); the pipeline multiplies in the detection score.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from service.errors import DegenerateInput, InferenceError
from service.geometry._guards import all_finite
from service.geometry.cuboid import fit_cuboid, scale_from_depth
from service.geometry.densepose import average_poses, select_best_pose
from service.geometry.pnp import PnPResult, solve_pnp_ransac, solve_pnp_uncertainty
from service.geometry.rigid import RigidFit, fit_rigid_ransac
from service.geometry.voting import vote_keypoints
from service.kinds.crop import CropWindow
from service.store.manifest import SolverSettings
from service.store.objects import ObjectModel


@dataclass(frozen=True)
class CropContext:
    """One detection as the solvers see it."""

    window: CropWindow
    obj: ObjectModel
    K: np.ndarray  # (3, 3)
    solver: SolverSettings
    input_size: int  # S: side of the network input (and of dense maps)
    depth_mm: np.ndarray | None = None  # (H, W) float32, 0 = invalid
    pts_centred_m: np.ndarray | None = None  # (N, 3) the points given to the model, minus c
    centroid_m: np.ndarray | None = None  # (3,) c, camera frame
    # category-level objects: the request's size along the object's scale axis, metres
    size_m: float | None = None


@dataclass(frozen=True)
class Solution:
    R_cam_from_obj: np.ndarray  # (3, 3)
    t_cam_from_obj_mm: np.ndarray  # (3,)
    confidence: float
    method: str
    inliers: int
    reprojection_error_px: float | None = None
    fit_rmse_mm: float | None = None
    size_m: tuple[float, float, float] | None = None
    # the box the pose's cuboid is drawn with, when the solver estimated it (category level);
    # None: the object's own box_mm
    box_mm: dict[str, float] | None = None


def _get(outputs: dict[str, np.ndarray], name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """One output with its shape checked (None = any size)."""
    a = outputs.get(name)
    if a is None:
        raise InferenceError(f"the pose model returned no output {name!r}")
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != len(shape) or any(
        s is not None and s != d for s, d in zip(shape, a.shape, strict=True)
    ):
        raise InferenceError(f"pose output {name!r} has shape {list(a.shape)}, expected {shape}")
    if not all_finite(a):
        raise InferenceError(f"pose output {name!r} holds NaN or Inf")
    return a


def _map_size(outputs: dict[str, np.ndarray], name: str, crop_size: int) -> int:
    """The side M of a square output map: the crop's size S or an integer fraction of it."""
    shape = np.shape(outputs.get(name, ()))
    m = int(shape[-1]) if len(shape) else crop_size
    if m < 1 or m > crop_size or crop_size % m:
        raise InferenceError(
            f"pose output {name!r} is {m} cells wide: maps must be {crop_size} (the crop size) "
            "or divide it"
        )
    return m


def _clip01(x: float) -> float:
    return float(min(max(x, 0.0), 1.0))


def _from_pnp(res: PnPResult, confidence: float, method: str) -> Solution:
    return Solution(
        res.R_cam_from_obj,
        res.t_cam_from_obj_mm,
        _clip01(confidence),
        method,
        res.num_inliers,
        reprojection_error_px=res.reprojection_error_px,
    )


def _from_fit(
    fit: RigidFit,
    t_mm: np.ndarray,
    confidence: float,
    method: str,
    size_m: tuple[float, float, float] | None = None,
) -> Solution:
    return Solution(
        fit.R,
        t_mm,
        _clip01(confidence),
        method,
        fit.num_inliers,
        fit_rmse_mm=fit.rmse,
        size_m=size_m,
    )


def keypoints2d_image_px(
    outputs: dict[str, np.ndarray], ctx: CropContext
) -> tuple[np.ndarray, np.ndarray]:
    """A ``keypoints2d`` crop's keypoints in image pixels (K, 2) and their confidences (K,)
    in 0..1."""
    k = len(ctx.obj.keypoints_mm)
    kp = _get(outputs, "keypoints", (k, 2))
    conf = np.clip(_get(outputs, "confidence", (k,)), 0.0, 1.0)
    return ctx.window.to_image_px(kp), conf


def solve_keypoints2d(outputs: dict[str, np.ndarray], ctx: CropContext) -> Solution:
    """``keypoints`` (K, 2) crop-normalised, ``confidence`` (K,) -> weighted PnP-RANSAC + LM;
    for a category-level object, the cuboid fit of :func:`solve_category_cuboid`."""
    uv_px, conf = keypoints2d_image_px(outputs, ctx)
    k = len(conf)
    mean_conf = float(np.add.reduce(conf)) / k  # conf.mean()'s value, without its overhead
    if mean_conf < ctx.solver.min_keypoint_confidence:
        raise DegenerateInput(
            f"keypoint confidence {mean_conf:.3f} is under the pipeline's "
            f"{ctx.solver.min_keypoint_confidence}",
            field="confidence",
        )
    if ctx.obj.scale_axis is not None:
        return solve_category_cuboid(uv_px, conf, ctx)
    res = solve_pnp_ransac(
        ctx.obj.keypoints_mm,
        uv_px,
        ctx.K,
        weights=np.maximum(conf, 1e-3),
        reprojection_px=ctx.solver.pnp_reprojection_px,
        iterations=ctx.solver.ransac_iterations,
    )
    # the inliers' mean confidence times their share (conf[mask].mean() * n / k, to the bit)
    n_in = res.num_inliers
    confidence = float(np.add.reduce(conf[res.inlier_mask])) / n_in * n_in / k
    return _from_pnp(res, confidence, "pnp_ransac_lm")


def solve_category_cuboid(uv_px: np.ndarray, conf: np.ndarray, ctx: CropContext) -> Solution:
    """A category-level object's 9 box keypoints (image px) -> pose, proportions and scale.

    The cuboid fit (``service.geometry.cuboid``) gives the box up to one factor; the factor
    comes from the request's ``size_m`` (the method says ``+request_size``), else from the depth
    image (``+depth_scale``), else from the object's typical box (``+default_size``). The
    object frame is the box's (origin at its centre).
    """
    obj, axis = ctx.obj, ctx.obj.scale_axis
    if axis is None or len(uv_px) != 9:
        raise DegenerateInput("a category-level object needs 9 box keypoints", field="keypoints")
    fit = fit_cuboid(uv_px, ctx.K, obj.box_size_mm, fixed_axis=axis)
    factor, how = 1.0, "default_size"
    if ctx.size_m is not None:
        factor, how = ctx.size_m * 1000.0 / float(fit.size_mm[axis]), "request_size"
    elif ctx.depth_mm is not None:
        try:
            factor, _ = scale_from_depth(fit, ctx.depth_mm, ctx.K)
            how = "depth_scale"
        except DegenerateInput:
            pass  # too little depth on the box: the typical size
    fit = fit.scaled(factor)
    size = fit.size_mm
    box = {f"min_{a}": -size[i] / 2 for i, a in enumerate("xyz")}
    box |= {f"size_{a}": float(size[i]) for i, a in enumerate("xyz")}
    return Solution(
        fit.R_cam_from_box,
        fit.t_cam_from_box_mm,
        _clip01(float(conf.mean())),
        f"cuboid_epnp_lm+{how}",
        len(uv_px),
        reprojection_error_px=fit.reprojection_error_px,
        size_m=(float(size[0]) / 1000.0, float(size[1]) / 1000.0, float(size[2]) / 1000.0),
        box_mm=box,
    )


@dataclass(frozen=True)
class VotedKeypoints:
    """A ``vectorfield`` crop's voted keypoints in image pixels."""

    uv_px: np.ndarray  # (K, 2)
    cov_px2: np.ndarray  # (K, 2, 2)
    inlier_fraction: np.ndarray  # (K,)
    mask_mean: float  # mean probability over the mask pixels that voted


def vectorfield_image_px(outputs: dict[str, np.ndarray], ctx: CropContext) -> VotedKeypoints:
    """``mask`` (M, M), ``vectors`` (2K, M, M) -> RANSAC voting -> the keypoints and their
    covariances in image pixels.

    The maps are the crop's size (M = S) or coarser (M = S / stride): map cell ``j`` covers crop
    pixels ``stride*j .. stride*(j+1) - 1``."""
    k, s = len(ctx.obj.keypoints_mm), ctx.input_size
    m = _map_size(outputs, "mask", s)
    mask_p = _get(outputs, "mask", (m, m))
    vectors = _get(outputs, "vectors", (2 * k, m, m))
    mask = mask_p >= 0.5
    if int(mask.sum()) < ctx.solver.min_mask_pixels:
        raise DegenerateInput(f"the predicted mask has {int(mask.sum())} pixels", field="mask")
    vote = vote_keypoints(
        mask,
        vectors,
        hypotheses=ctx.solver.voting_hypotheses,
        cosine_threshold=ctx.solver.voting_cosine,
        min_pixels=ctx.solver.min_mask_pixels,
    )
    u, v = ctx.window.map_to_image_px(vote.means_px[:, 0], vote.means_px[:, 1], m, s)
    return VotedKeypoints(
        np.stack([u, v], axis=1),
        vote.covariances_px2 * (ctx.window.side / m) ** 2,
        vote.inlier_fraction,
        float(mask_p[mask].mean()),
    )


def solve_vectorfield(outputs: dict[str, np.ndarray], ctx: CropContext) -> Solution:
    """The keypoints voted by :func:`vectorfield_image_px` -> uncertainty-aware PnP."""
    kp = vectorfield_image_px(outputs, ctx)
    res = solve_pnp_uncertainty(ctx.obj.keypoints_mm, kp.uv_px, kp.cov_px2, ctx.K)
    confidence = kp.mask_mean * float(np.mean(kp.inlier_fraction))
    return _from_pnp(res, confidence, "voting_uncertainty_pnp")


def solve_keypoints3d(outputs: dict[str, np.ndarray], ctx: CropContext) -> Solution:
    """``keypoints`` (K, 3) metres relative to the centroid, ``confidence`` (K,) optional ->
    weighted Kabsch-RANSAC of ``keypoints_mm`` onto them."""
    if ctx.centroid_m is None:
        raise DegenerateInput("keypoints3d needs depth points", field="depth")
    k = len(ctx.obj.keypoints_mm)
    kp_rel_m = _get(outputs, "keypoints", (k, 3))
    conf = (
        np.clip(_get(outputs, "confidence", (k,)), 0.0, 1.0)
        if "confidence" in outputs
        else np.ones(k)
    )
    kp_cam_mm = (kp_rel_m + ctx.centroid_m) * 1000.0
    fit = fit_rigid_ransac(
        ctx.obj.keypoints_mm,
        kp_cam_mm,
        inlier_threshold=ctx.solver.kabsch_inlier_mm,
        iterations=ctx.solver.ransac_iterations,
        weights=np.maximum(conf, 1e-3),
    )
    confidence = float(conf[fit.inlier_mask].mean()) * fit.num_inliers / k
    return _from_fit(fit, fit.t, confidence, "kabsch_ransac")


def solve_densepose(outputs: dict[str, np.ndarray], ctx: CropContext) -> Solution:
    """Per input point: ``rotation`` (N, 4) quaternion xyzw, ``translation`` (N, 3) metres from
    the point, ``confidence`` (N,) -> the best point's pose or the weighted average."""
    if ctx.pts_centred_m is None or ctx.centroid_m is None:
        raise DegenerateInput("densepose needs depth points", field="depth")
    n = len(ctx.pts_centred_m)
    quats = _get(outputs, "rotation", (n, 4))
    offsets_m = _get(outputs, "translation", (n, 3))
    conf = _get(outputs, "confidence", (n,))
    t_cam_m = ctx.pts_centred_m + offsets_m + ctx.centroid_m
    if ctx.solver.densepose_mode == "average":
        res = average_poses(quats, t_cam_m, conf)
        method = "densepose_weighted_average"
    else:
        res = select_best_pose(quats, t_cam_m, conf)
        method = "densepose_best_point"
    return Solution(
        res.R,
        np.asarray(res.t, dtype=np.float64) * 1000.0,
        _clip01(float(res.confidence)),
        method,
        n,
    )


def _nocs_cells(
    outputs: dict[str, np.ndarray], ctx: CropContext
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The mask cells (probability >= 0.5) of a ``nocs`` (3, M, M) + ``mask`` (M, M) output:
    their coordinates (N, 3) minus 0.5 (box centre at 0, unit box diagonal), their mask
    probabilities (N,) and their image pixels u, v (N,) each."""
    s = ctx.input_size
    m = _map_size(outputs, "mask", s)
    nocs = _get(outputs, "nocs", (3, m, m))
    mask_p = _get(outputs, "mask", (m, m))
    rows, cols = np.nonzero(mask_p >= 0.5)
    if len(rows) < ctx.solver.min_mask_pixels:
        raise DegenerateInput(f"the predicted mask has {len(rows)} cells", field="mask")
    u, v = ctx.window.map_to_image_px(cols, rows, m, s)
    return nocs[:, rows, cols].T - 0.5, mask_p[rows, cols], u, v


def _box_centre_and_diagonal(obj: ObjectModel) -> tuple[np.ndarray, float]:
    lo = np.array([obj.box_mm[k] for k in ("min_x", "min_y", "min_z")])
    size = obj.box_size_mm
    return lo + size / 2.0, float(np.linalg.norm(size))


def solve_nocs(outputs: dict[str, np.ndarray], ctx: CropContext) -> Solution:
    """``nocs`` (3, M, M), ``mask`` (M, M) -> a pose; the maps are the crop's size or coarser,
    as for :func:`solve_vectorfield`. With depth (solver ``nocs_solver`` "umeyama", or "auto"
    and a depth image): Umeyama-RANSAC with scale onto the depth points, giving pose and size.
    Otherwise ("pnp", or "auto" without depth): the coordinates become object points through
    the object's box and PnP-RANSAC solves them against their pixels (RGB only)."""
    how = ctx.solver.nocs_solver
    if how == "pnp" or (how == "auto" and ctx.depth_mm is None):
        return _solve_nocs_pnp(outputs, ctx)
    if ctx.depth_mm is None:
        raise DegenerateInput("nocs needs a depth image", field="depth")
    src_all, prob_all, u, v = _nocs_cells(outputs, ctx)
    h, w = ctx.depth_mm.shape
    ui, vi = np.rint(u).astype(np.int64), np.rint(v).astype(np.int64)
    inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    z_mm = np.zeros(len(u))
    z_mm[inside] = ctx.depth_mm[vi[inside], ui[inside]]
    ok = inside & (z_mm > 0) & np.isfinite(z_mm)
    if int(ok.sum()) < ctx.solver.min_mask_pixels:
        raise DegenerateInput(f"only {int(ok.sum())} mask pixels have valid depth", field="depth")
    fx, fy, cx, cy = ctx.K[0, 0], ctx.K[1, 1], ctx.K[0, 2], ctx.K[1, 2]
    z = z_mm[ok]
    dst_mm = np.stack([(u[ok] - cx) * z / fx, (v[ok] - cy) * z / fy, z], axis=1)
    src_nocs = src_all[ok]
    fit = fit_rigid_ransac(
        src_nocs,
        dst_mm,
        inlier_threshold=ctx.solver.nocs_inlier_m * 1000.0,
        iterations=ctx.solver.ransac_iterations,
        with_scale=True,
    )
    inl = fit.inlier_mask
    # the fit maps NOCS (origin at the box centre) to the camera; the pose is the object frame's
    centre_mm, diagonal_mm = _box_centre_and_diagonal(ctx.obj)
    t_mm = fit.t - fit.scale * (fit.R @ (centre_mm / diagonal_mm))
    # NOCS (Wang et al. 2019): the box is symmetric about the NOCS centre
    extent = 2.0 * np.abs(src_nocs[inl]).max(axis=0)
    size_m = tuple(float(x) for x in extent * fit.scale / 1000.0)
    confidence = float(prob_all[ok].mean()) * fit.num_inliers / len(z)
    return _from_fit(
        fit, t_mm, confidence, "umeyama_ransac", size_m=(size_m[0], size_m[1], size_m[2])
    )


def _solve_nocs_pnp(outputs: dict[str, np.ndarray], ctx: CropContext) -> Solution:
    """NOCS -> object points (mm) through the object's box -> weighted PnP-RANSAC + LM on the
    cells' pixels. A category-level object's box is its typical one, scaled to the request's
    ``size_m`` when it gives one: without depth the scale is not observable."""
    src, prob, u, v = _nocs_cells(outputs, ctx)
    centre_mm, diagonal_mm = _box_centre_and_diagonal(ctx.obj)
    axis = ctx.obj.scale_axis
    if axis is not None and ctx.size_m is not None:
        factor = ctx.size_m * 1000.0 / float(ctx.obj.box_size_mm[axis])
        diagonal_mm *= factor
        centre_mm = centre_mm * factor
    pts_mm = src * diagonal_mm + centre_mm
    res = solve_pnp_ransac(
        pts_mm,
        np.stack([u, v], axis=1),
        ctx.K,
        weights=np.maximum(prob, 1e-3),
        reprojection_px=ctx.solver.pnp_reprojection_px,
        iterations=ctx.solver.ransac_iterations,
    )
    confidence = float(prob[res.inlier_mask].mean()) * res.num_inliers / len(prob)
    return _from_pnp(res, confidence, "nocs_pnp_ransac_lm")
