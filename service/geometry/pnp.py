"""Perspective-n-Point: robust RANSAC + weighted LM, and PVNet's uncertainty-aware variant.

A pose maps object to camera coordinates, ``x_cam = R_cam_from_obj @ x_obj + t_cam_from_obj_mm``;
object points are in millimetres, image points in pixels (``u`` = column, ``v`` = row), ``K`` is a
distortion-free pinhole matrix. The solves are compiled (:mod:`~service.geometry.pnp_minimal`:
P3P for RANSAC's minimal samples, POSIT for seeds; :mod:`~service.geometry.pnp_kernels`: the
scoring and a weighted Levenberg-Marquardt, since ``cv2.solvePnPRefineLM`` takes neither weights
nor covariances); OpenCV's SQPnP remains for coplanar points, which POSIT cannot take.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.errors import DegenerateInput, ShapeError, SolverFailed
from service.geometry._guards import all_finite, as_intrinsics, as_points, as_weights
from service.geometry.pnp_kernels import p3p_chunk_best, spread
from service.geometry.pnp_minimal import posit
from service.geometry.ransac import adaptive_iterations
from service.geometry.reprojection import Reprojection, refine_lm

__all__ = ["PnPResult", "solve_pnp_ransac", "solve_pnp_uncertainty"]

# A minimal sample is 3 points: P3P (Grunert's, compiled with the scoring in
# pnp_kernels.p3p_chunk_best: ~2 us a sample against ~10 us for OpenCV's AP3P call alone) gives up
# to 4 poses, and all are scored on every point (instead of letting a 4th point pick one), so the
# adaptive count is that of 3-point samples. Local optimisation (an SQPnP solve on the inliers of
# each new best hypothesis) makes up for their noisier poses.
_SAMPLE = 3
_CHUNK = 16  # samples solved between two adaptive-stopping checks
_POSIT_ITERATIONS = 20  # POSIT's cap (it converges in a handful on a keypoint crop's object)
_COLLINEAR_RATIO = 1e-6
_SEED_SHARE = 2.0 / 3.0  # the confidence seed solves with this share of the top-weighted points
_SEED_MIN = 6  # ... and at least this many (SQPnP is steadier, and faster, above its minimum)
_NO_ERRORS = np.zeros(0)
Pose = tuple[NDArray[np.float64], NDArray[np.float64]]  # (R_cam_from_obj (3, 3), t_mm (3,))
_NO_INLIERS = np.zeros(0, dtype=bool)


@dataclass(frozen=True)
class PnPResult:
    """A camera-from-object pose found by PnP.

    Attributes:
        R_cam_from_obj: (3, 3) float64 rotation, object -> camera.
        t_cam_from_obj_mm: (3,) float64 translation, object -> camera, mm.
        inlier_mask: (N,) bool over the input correspondences (False for unusable ones).
        reprojection_error_px: mean Euclidean reprojection error over the inliers, pixels.
        num_inliers: number of True entries of ``inlier_mask``.
    """

    R_cam_from_obj: NDArray[np.float64]
    t_cam_from_obj_mm: NDArray[np.float64]
    inlier_mask: NDArray[np.bool_]
    reprojection_error_px: float
    num_inliers: int


def _check_inputs(
    pts_obj_mm: ArrayLike, uv_px: ArrayLike, K: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    P = as_points(pts_obj_mm, 3, "pts_obj_mm", finite=False)
    uv = as_points(uv_px, 2, "uv_px", finite=False)
    if P.shape[0] != uv.shape[0]:
        raise ShapeError(
            f"pts_obj_mm has {P.shape[0]} rows but uv_px has {uv.shape[0]}", field="uv_px"
        )
    return P, uv, as_intrinsics(K)


def _usable_indices(
    P: NDArray[np.float64], uv: NDArray[np.float64], w: NDArray[np.float64] | None
) -> NDArray[np.intp]:
    """Indices of the correspondences with finite coordinates and a weight > 0 (NaN weight: no)."""
    usable = np.isfinite(P).all(axis=1) & np.isfinite(uv).all(axis=1)
    if w is not None:
        usable &= w > 0  # NaN compares False
    return np.flatnonzero(usable)


def _spread(P: NDArray[np.float64], uv: NDArray[np.float64]) -> tuple[float, float, float]:
    """How the points spread (:func:`~service.geometry.pnp_kernels.spread`); a non-finite point
    makes the figures non-finite."""
    return spread(np.ascontiguousarray(P), np.ascontiguousarray(uv))


def _check_spread(spread: tuple[float, float, float]) -> None:
    """DegenerateInput when the object points are (near) collinear or the image points coincide
    (``spread`` from :func:`_spread`)."""
    trace, minors, uv_spread = spread
    if not trace > 0 or minors < _COLLINEAR_RATIO**2 * trace * trace:
        raise DegenerateInput("object points are collinear or coincide", field="pts_obj_mm")
    if uv_spread < 1e-18:
        raise DegenerateInput("image points coincide", field="uv_px")


def _solve(
    prob: Reprojection, rows: NDArray[np.intp] | NDArray[np.bool_] | None, flag: int
) -> Pose | None:
    """The pose ``(R, t)`` that OpenCV's ``flag`` solver finds for the ``rows`` of ``prob``
    (None: all), or None when it fails. It may be non-finite (its errors then are)."""
    P, uv = (prob.P, prob.uv_cv) if rows is None else (prob.P[rows], prob.uv_cv[rows])
    try:
        ok, rvec, tvec = cv2.solvePnP(P, uv, prob.K_cv, None, flags=flag)
    except cv2.error:
        return None
    if not ok:
        return None
    R = np.asarray(cv2.Rodrigues(rvec)[0], dtype=np.float64)
    return R, np.asarray(tvec, dtype=np.float64).reshape(3)


class _Search:
    """The best hypothesis so far, by MSAC cost ``sum min(e_i^2, thr^2)``."""

    __slots__ = ("prob", "thr2", "pose", "cost", "e2", "inliers", "count", "polished")

    def __init__(self, prob: Reprojection, thr2: float) -> None:
        self.prob, self.thr2 = prob, thr2
        self.pose: Pose | None = None  # None: no hypothesis yet (e2, inliers unset)
        self.cost = math.inf
        self.e2: NDArray[np.float64] = _NO_ERRORS
        self.inliers: NDArray[np.bool_] = _NO_INLIERS
        self.count = 0
        self.polished = False  # the pose is the weighted LM optimum over every point

    def offer(
        self,
        pose: Pose | None,
        e2: NDArray[np.float64] | None = None,
        *,
        polished: bool = False,
    ) -> bool:
        """Score ``pose`` on every point (``e2``: its squared errors, when known) and keep it
        if it is the best so far; ``polished``: it is the weighted LM optimum over every point
        (the refinement has nothing to add if all are inliers)."""
        if pose is None:
            return False
        if e2 is None:
            e2 = self.prob.sq_errors(*pose)
        cost = float(np.add.reduce(np.minimum(e2, self.thr2)))
        if not cost < self.cost:  # NaN (a non-finite pose) included
            return False
        self._keep(pose, cost, e2, polished)
        return True

    def _keep(
        self, pose: Pose, cost: float, e2: NDArray[np.float64], polished: bool = False
    ) -> None:
        self.pose, self.cost, self.e2, self.polished = pose, cost, e2, polished
        self.inliers = e2 < self.thr2
        self.count = int(np.count_nonzero(self.inliers))

    def fit(
        self, weights: NDArray[np.float64], rows: NDArray[np.bool_] | NDArray[np.intp] | None = None
    ) -> bool:
        """Offer the pose that POSIT and then weighted LM fit to the ``rows`` (a mask or
        indices; None: every point) with ``weights`` (n,); where POSIT does not apply (coplanar
        rows), OpenCV's SQPnP solve of the rows. True if kept."""
        prob = self.prob
        if rows is None:
            w = weights
        else:
            w = np.zeros(prob.n)
            w[rows] = weights[rows]
        ok, R, t = posit(prob.P, prob.uv, prob.K, w, _POSIT_ITERATIONS)
        if not ok:
            return self.offer(_solve(prob, rows, cv2.SOLVEPNP_SQPNP))
        R, t, e2 = refine_lm(prob, R, t, weights=w)
        return self.offer((R, t), e2, polished=rows is None)

    def local_optimisation(self, weights: NDArray[np.float64]) -> bool:
        """Offer the fit to the best hypothesis' inliers (LO-RANSAC); True if kept."""
        if _SEED_MIN <= self.count < self.prob.n:
            return self.fit(weights, self.inliers)
        return False

    def ransac(
        self, weights: NDArray[np.float64], *, iterations: int, confidence: float, seed: int
    ) -> None:
        """Minimal-sample hypotheses drawn by ``weights`` (n,), scored in chunks, each new best
        one re-solved on its inliers; as many as the adaptive count asks, at most
        ``iterations``."""
        prob = self.prob
        n = self.prob.n
        rng = np.random.default_rng(seed)
        needed = adaptive_iterations(self.count / n, _SAMPLE, confidence, iterations)
        done = 0
        while done < min(needed, iterations):
            m = min(_CHUNK, min(needed, iterations) - done)
            # Efraimidis-Spirakis: the largest u^(1/w) are a weighted sample, no replacement
            # (equal weights of 1 leave the keys, and so the samples, exactly unweighted ones).
            keys = np.log(rng.random((m, n))) / weights
            samples = np.ascontiguousarray(np.argpartition(-keys, _SAMPLE - 1, axis=1)[:, :_SAMPLE])
            done += m
            cost, R, t = p3p_chunk_best(prob.P, prob.uv, prob.K, samples, self.thr2)
            if cost < self.cost:
                self._keep((R, t), cost, prob.sq_errors(R, t))
                self.local_optimisation(weights)
                needed = adaptive_iterations(self.count / n, _SAMPLE, confidence, iterations)


def _finish(
    pose: Pose,
    e2: NDArray[np.float64],
    inliers: NDArray[np.bool_],
    count: int,
    usable_idx: NDArray[np.intp] | None,
    n_total: int,
    min_inliers: int,
) -> PnPResult:
    """The result for ``pose``, the squared errors ``e2`` (n,) of the usable points
    at it and their ``inliers`` (n,, ``count`` of them True); ``usable_idx`` (n,) are their rows
    among the caller's ``n_total`` correspondences (None: all)."""
    if count < min_inliers:
        raise SolverFailed(f"PnP kept {count} inliers, fewer than min_inliers={min_inliers}")
    e2_in = e2 if count == e2.size else e2[inliers]
    # a non-finite pose makes these errors non-finite too: one check covers the pose as well
    if not all_finite(e2_in):
        raise SolverFailed("PnP pose is non-finite or puts inlier points behind the camera")
    R, t = pose
    if usable_idx is None:
        mask = inliers
    else:
        mask = np.zeros(n_total, dtype=bool)
        mask[usable_idx[inliers]] = True
    return PnPResult(R, t, mask, float(np.add.reduce(np.sqrt(e2_in))) / count, count)


def solve_pnp_ransac(
    pts_obj_mm: ArrayLike,
    uv_px: ArrayLike,
    K: ArrayLike,
    *,
    weights: ArrayLike | None = None,
    reprojection_px: float = 8.0,
    iterations: int = 100,
    seed: int = 0,
    min_inliers: int = 4,
    confidence: float = 0.999,
    refine: bool = True,
    seed_accept_ratio: float = 0.7,
) -> PnPResult:
    """Robust PnP: seeded RANSAC over minimal P3P solves, then weighted LM on the inliers.

    Seeds first: a fit to every point (POSIT, then LM weighted by ``weights``; SQPnP where the
    points are coplanar) and, when the weights differ, the same fit to the top-weighted two
    thirds (at least 6) of the points (keypoint confidences put the model's mistakes last). When
    every usable point is an inlier of the better seed, or at least ``seed_accept_ratio`` of them
    are (after one re-fit on its inliers), RANSAC is skipped: the common case for a model's
    keypoints. Otherwise hypotheses come from 3-point samples drawn (weighted by ``weights``,
    without replacement) with ``np.random.default_rng(seed)``, every P3P pose of a sample scored
    by MSAC, each new best one re-fitted on its inliers, and the iteration count adapts to the
    best inlier ratio at ``confidence``. The seeds being LM fits, ``refine=False`` still returns
    a refined pose when a seed wins.

    Args:
        pts_obj_mm: (N, 3) object-frame points, mm.
        uv_px: (N, 2) their image points ``(u, v)``, pixels.
        K: (3, 3) pinhole intrinsics, pixels.
        weights: optional (N,) weights >= 0 (e.g. keypoint confidences); weight 0 or NaN, or a
            non-finite point, makes a correspondence unusable.
        reprojection_px: inlier threshold on the reprojection error, pixels.
        iterations: maximum number of RANSAC hypotheses.
        seed: seed of the sampling generator (the result is deterministic for a seed).
        min_inliers: fewest inliers accepted (at least 4).
        confidence: RANSAC stopping confidence for the adaptive iteration count.
        refine: run the weighted LM refinement of the winner on its inliers (on by default).
        seed_accept_ratio: share of the usable points that must be inliers of a seed for RANSAC
            to be skipped; above 1, RANSAC runs unless every point is an inlier.

    Returns:
        :class:`PnPResult`; ``reprojection_error_px`` is the unweighted mean over inliers.

    Raises:
        ShapeError: wrong shapes, negative or infinite weights.
        DegenerateInput: fewer than 4 usable points, collinear object points, coincident image
            points, or a non-pinhole ``K``.
        SolverFailed: no hypothesis with ``min_inliers`` inliers in front of the camera.
    """
    P_all, uv_all, Km = _check_inputs(pts_obj_mm, uv_px, K)
    n_total = P_all.shape[0]
    w_all = as_weights(weights, n_total)
    if not (reprojection_px > 0) or iterations < 1 or not (seed_accept_ratio > 0):
        raise ShapeError(
            "reprojection_px and seed_accept_ratio must be > 0 and iterations >= 1",
            field="reprojection_px",
        )
    P, uv, w, usable_idx = _usable(P_all, uv_all, w_all)
    n = P.shape[0]
    min_inliers = max(4, int(min_inliers))
    prob = Reprojection(P, uv, Km)

    search = _Search(prob, float(reprojection_px) ** 2)
    weights = np.ones(n) if w is None else w
    search.fit(weights)
    if search.count < n:
        accept = max(min_inliers, math.ceil(seed_accept_ratio * n))
        top = max(_SEED_MIN, math.ceil(_SEED_SHARE * n))
        if w is not None and top < n and np.minimum.reduce(w) < np.maximum.reduce(w):
            search.fit(weights, np.argpartition(-w, top - 1)[:top])
        if search.count < accept:
            search.local_optimisation(weights)
        if search.count < accept and n > _SAMPLE:
            search.ransac(weights, iterations=iterations, confidence=confidence, seed=seed)
    if search.pose is None or search.count < min_inliers:
        raise SolverFailed(
            f"PnP-RANSAC found no pose with {min_inliers} inliers within {reprojection_px} px"
        )
    pose, e2, inliers, count = search.pose, search.e2, search.inliers, search.count
    if refine and not (search.polished and count == n):
        pose, e2, inliers, count = _refine(search, pose, w, min_inliers)
    return _finish(pose, e2, inliers, count, usable_idx, n_total, min_inliers)


def _usable(
    P_all: NDArray[np.float64], uv_all: NDArray[np.float64], w_all: NDArray[np.float64] | None
) -> tuple[
    NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None, NDArray[np.intp] | None
]:
    """The usable correspondences ``(P, uv, w)`` and their rows (None: all), after the checks
    that at least 4 are usable and spread out (DegenerateInput otherwise)."""
    n_total = P_all.shape[0]
    spread = _spread(P_all, uv_all) if n_total >= 4 else None
    if (
        spread is not None
        and math.isfinite(sum(spread))
        and (w_all is None or np.minimum.reduce(w_all) > 0)
    ):
        _check_spread(spread)  # the common case: every point finite and weighing > 0
        return P_all, uv_all, w_all, None
    # some point is non-finite or weighs 0 or NaN (or the inputs overflow): find the usable ones
    idx = _usable_indices(P_all, uv_all, w_all)
    if idx.size < 4:
        raise DegenerateInput(
            f"PnP needs at least 4 usable correspondences, got {idx.size}", field="pts_obj_mm"
        )
    if idx.size == n_total and spread is not None:
        _check_spread(spread)
        return P_all, uv_all, w_all, None
    P, uv = P_all[idx], uv_all[idx]
    _check_spread(_spread(P, uv))
    return P, uv, None if w_all is None else w_all[idx], idx


def _refine(
    search: _Search, pose: Pose, w: NDArray[np.float64] | None, min_inliers: int
) -> tuple[Pose, NDArray[np.float64], NDArray[np.bool_], int]:
    """Weighted LM from the best hypothesis ``pose`` of ``search`` on its inliers, a
    re-selection of the inliers at the refined pose, and once more if they changed; returns
    ``(pose, e2, inliers, count)``."""
    prob, n = search.prob, search.prob.n
    inliers, count, e2 = search.inliers, search.count, search.e2
    for _ in range(2):
        if w is None:
            wts = inliers.astype(np.float64)
        else:
            wts = w if count == n else w * inliers
        R, t, e2 = refine_lm(prob, *pose, weights=wts)
        pose = (R, t)
        new = e2 < search.thr2
        new_count = int(np.count_nonzero(new))
        if new_count == count and (count == n or bool((new == inliers).all())):
            break
        if new_count < min_inliers:
            break  # keep the refined set
        inliers, count = new, new_count
    return pose, e2, inliers, count


def _whitening_from_cov(cov: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """(N, 2, 2) whitening matrices ``W = L^T`` with ``L L^T = cov^-1``, and a mask of the valid
    ones (finite, symmetric positive definite)."""
    a, b, d = cov[:, 0, 0], 0.5 * (cov[:, 0, 1] + cov[:, 1, 0]), cov[:, 1, 1]
    det = a * d - b * b
    with np.errstate(invalid="ignore", divide="ignore"):
        valid = np.isfinite(det) & (det > 0) & (a > 0)
        i11, i12, i22 = d / det, -b / det, a / det
        l11 = np.sqrt(i11)
        l21 = i12 / l11
        l22 = np.sqrt(i22 - l21 * l21)
    valid &= np.isfinite(l11) & np.isfinite(l21) & np.isfinite(l22)
    W = np.zeros_like(cov)
    W[:, 0, 0], W[:, 0, 1], W[:, 1, 1] = l11, l21, l22
    W[~valid] = 0.0
    return W, valid


def solve_pnp_uncertainty(
    pts_obj_mm: ArrayLike,
    uv_mean_px: ArrayLike,
    uv_cov_px2: ArrayLike,
    K: ArrayLike,
    *,
    init: PnPResult | None = None,
    reprojection_px: float = 8.0,
    iterations: int = 100,
    seed: int = 0,
    min_variance_px2: float = 1e-4,
) -> PnPResult:
    """PVNet's uncertainty-driven PnP: minimise the Mahalanobis reprojection error.

    Starts from ``init`` (or a :func:`solve_pnp_ransac` on the means, weighted by the inverse
    standard deviation ``1 / sqrt(trace(cov) / 2)``), then runs LM on the residuals whitened by
    ``L^T`` where ``L L^T = cov^-1`` (Cholesky), over the initial inliers with a valid covariance.

    Args:
        pts_obj_mm: (N, 3) object-frame keypoints, mm.
        uv_mean_px: (N, 2) voted keypoint means ``(u, v)``, pixels.
        uv_cov_px2: (N, 2, 2) their covariances, px^2; non-positive-definite ones make a point
            unusable. ``min_variance_px2`` is added to the diagonal to keep near-singular ones sane.
        K: (3, 3) pinhole intrinsics, pixels.
        init: an initial pose (its ``inlier_mask`` selects the points refined).
        reprojection_px, iterations, seed: passed to the initial :func:`solve_pnp_ransac`.

    Returns:
        :class:`PnPResult` whose ``inlier_mask`` is the set refined and whose
        ``reprojection_error_px`` is the mean Euclidean (not Mahalanobis) error over it.

    Raises:
        ShapeError, DegenerateInput, SolverFailed: as :func:`solve_pnp_ransac`.
    """
    P_all, uv_all, Km = _check_inputs(pts_obj_mm, uv_mean_px, K)
    n_total = P_all.shape[0]
    cov = np.asarray(uv_cov_px2, dtype=np.float64)
    if cov.shape != (n_total, 2, 2):
        raise ShapeError(
            f"uv_cov_px2 must have shape ({n_total}, 2, 2), got {cov.shape}", field="uv_cov_px2"
        )
    cov = cov + float(min_variance_px2) * np.eye(2)
    W_all, valid = _whitening_from_cov(cov)
    with np.errstate(invalid="ignore"):
        std = np.sqrt(np.where(valid, (cov[:, 0, 0] + cov[:, 1, 1]) / 2.0, np.nan))
    weights = np.where(valid & np.isfinite(std), 1.0 / std, 0.0)
    if init is None:
        init = solve_pnp_ransac(
            P_all,
            uv_all,
            Km,
            weights=weights,
            reprojection_px=reprojection_px,
            iterations=iterations,
            seed=seed,
        )
    elif init.inlier_mask.shape != (n_total,):
        raise ShapeError(f"init.inlier_mask must have shape ({n_total},)", field="init")
    use = (
        init.inlier_mask & valid & np.isfinite(P_all).all(axis=1) & np.isfinite(uv_all).all(axis=1)
    )
    idx = np.flatnonzero(use)
    if idx.size < 4:
        raise DegenerateInput(
            f"uncertainty PnP needs 4 points with valid covariance, got {idx.size}",
            field="uv_cov_px2",
        )
    # through the Rodrigues vector and back: a caller's nearly orthonormal R becomes a rotation
    rvec0 = cv2.Rodrigues(np.asarray(init.R_cam_from_obj, dtype=np.float64))[0]
    R0 = np.asarray(cv2.Rodrigues(rvec0)[0], dtype=np.float64)
    t0 = np.asarray(init.t_cam_from_obj_mm, np.float64).reshape(3)
    P, uv = P_all[idx], uv_all[idx]
    _check_spread(_spread(P, uv))
    prob = Reprojection(P, uv, Km)
    R, t, e2 = refine_lm(prob, R0, t0, whiten=W_all[idx])
    return _finish((R, t), e2, np.ones(idx.size, dtype=bool), idx.size, idx, n_total, 4)
