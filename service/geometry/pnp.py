"""Perspective-n-Point: robust RANSAC + weighted LM, and PVNet's uncertainty-aware variant.

A pose maps object to camera coordinates, ``x_cam = R_cam_from_obj @ x_obj + t_cam_from_obj_mm``;
object points are in millimetres, image points in pixels (``u`` = column, ``v`` = row), ``K`` is a
distortion-free pinhole matrix. OpenCV does the minimal and all-points solves (EPnP, SQPnP); the
refinement is our own Levenberg-Marquardt on the rotation vector and translation, because
``cv2.solvePnPRefineLM`` takes neither weights nor covariances.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.errors import DegenerateInput, ShapeError, SolverFailed
from service.geometry._guards import all_finite, as_intrinsics, as_points, as_weights
from service.geometry.ransac import adaptive_iterations

__all__ = ["PnPResult", "solve_pnp_ransac", "solve_pnp_uncertainty"]

_SAMPLE = 4  # EPnP's minimum; the issue names SQPnP or EPnP as minimal solvers
_CHUNK = 16  # hypotheses solved between two adaptive-stopping checks
_COLLINEAR_RATIO = 1e-6
# LM takes a step below this (rad; and times the depth, mm) without evaluating it, and stops:
# 1e-4 rad = 0.006 deg, 0.06 mm at 600 mm, well under what 1 px of keypoint noise leaves.
_STEP_TOL = 1e-4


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


class _Correspondences(NamedTuple):
    """The correspondences a solve works on, with the camera: ``P`` (n, 3) object points, mm;
    ``uv`` (n, 2) image points, px; ``K`` (3, 3) pinhole intrinsics, px."""

    P: NDArray[np.float64]
    uv: NDArray[np.float64]
    K: NDArray[np.float64]

    def subset(self, keep: NDArray[np.bool_]) -> _Correspondences:
        """The rows where ``keep`` (n,) is True (no copy when it is True everywhere)."""
        if np.count_nonzero(keep) == keep.size:
            return self
        return _Correspondences(self.P[keep], self.uv[keep], self.K)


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
    if all_finite(P) and all_finite(uv) and (w is None or float(w.min()) > 0):
        return np.arange(P.shape[0])  # the common case, without per-row reductions
    usable = np.isfinite(P).all(axis=1) & np.isfinite(uv).all(axis=1)
    if w is not None:
        usable &= w > 0  # NaN compares False
    return np.flatnonzero(usable)


def _check_spread(corr: _Correspondences) -> None:
    """DegenerateInput when the object points are (near) collinear or the image points coincide."""
    P, uv = corr.P, corr.uv
    c = P - P.sum(axis=0) * (1.0 / P.shape[0])
    (a, b, d), (_, e, f), (_, _, g) = (c.T @ c).tolist()
    # second invariant of the scatter matrix = sum of the products of its eigenvalue pairs:
    # (near) zero relative to trace^2 iff at most one direction has spread, i.e. collinear
    trace = a + e + g
    minors = a * e + a * g + e * g - b * b - d * d - f * f
    if not trace > 0 or minors < _COLLINEAR_RATIO**2 * trace * trace:
        raise DegenerateInput("object points are collinear or coincide", field="pts_obj_mm")
    if float(np.abs(uv - uv[0]).max()) < 1e-9:
        raise DegenerateInput("image points coincide", field="uv_px")


def _sq_errors(
    corr: _Correspondences, R: NDArray[np.float64], t: NDArray[np.float64]
) -> NDArray[np.float64]:
    """(n,) squared reprojection errors (px^2) for one pose; ``inf`` at or behind the camera."""
    P, uv, K = corr.P, corr.uv, corr.K
    X = P @ R.T + t
    z = X[:, 2]
    front = z > 0
    if front.all():
        d = (X @ K[:2].T) / z[:, None] - uv
        return d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        d = (X @ K[:2].T) / z[:, None] - uv
    e2 = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]
    e2[~front] = np.inf
    return e2


def _sq_errors_batch(
    corr: _Correspondences, R: NDArray[np.float64], t: NDArray[np.float64]
) -> NDArray[np.float64]:
    """(H, n) squared reprojection errors for a stack of H poses ``R (H,3,3)``, ``t (H,3)``."""
    X = np.matmul(corr.P, R.transpose(0, 2, 1)) + t[:, None, :]
    z = X[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        proj = (X @ corr.K[:2].T) / z[..., None]
    e2 = ((proj - corr.uv) ** 2).sum(axis=2)
    e2[~(z > 0)] = np.inf
    return e2


def _rotation(rvec: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotation matrix (3, 3) of a Rodrigues vector."""
    return np.asarray(cv2.Rodrigues(rvec)[0], dtype=np.float64)


def _solve(
    P: NDArray[np.float64], uv: NDArray[np.float64], K: NDArray[np.float64], flag: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    try:
        ok, rvec, tvec = cv2.solvePnP(P, uv, K, None, flags=flag)
    except cv2.error:
        return None
    if not ok or not math.isfinite(float(rvec.sum()) + float(tvec.sum())):
        return None
    return np.asarray(rvec, dtype=np.float64).reshape(3), np.asarray(tvec, np.float64).reshape(3)


def _lm_refine(
    corr: _Correspondences,
    rvec: NDArray[np.float64],
    tvec: NDArray[np.float64],
    *,
    sqrt_w: NDArray[np.float64] | None = None,
    whiten: NDArray[np.float64] | None = None,
    max_iterations: int = 20,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Levenberg-Marquardt on ``(rvec, t)`` minimising ``sum |W_i (proj_i - uv_i)|^2``.

    ``W_i`` is ``sqrt_w[i] * I`` (weighted least squares) or ``whiten[i]`` (2x2, e.g. the transposed
    Cholesky factor of an inverse covariance, giving the Mahalanobis error). The Jacobian is
    OpenCV's analytic one from ``cv2.projectPoints``.
    """
    P, uv, K = corr.P, corr.uv, corr.K
    n = P.shape[0]
    sw2 = None if sqrt_w is None else np.repeat(sqrt_w, 2)
    uv_flat = uv.reshape(-1)

    def residual(
        rv: NDArray[np.float64], tv: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        proj, J = cv2.projectPoints(P, rv, tv, K, None)
        r = np.asarray(proj, dtype=np.float64).reshape(-1) - uv_flat
        J6 = np.asarray(J, dtype=np.float64)[:, :6]
        if sw2 is not None:
            return r * sw2, J6 * sw2[:, None]
        if whiten is not None:
            r = np.matmul(whiten, r.reshape(n, 2, 1)).reshape(-1)
            return r, np.matmul(whiten, J6.reshape(n, 2, 6)).reshape(2 * n, 6)
        return r, J6

    rv, tv = rvec.astype(np.float64).reshape(3), tvec.astype(np.float64).reshape(3)
    r, J = residual(rv, tv)
    cost = float(r @ r)
    A = J.T @ J
    g = J.T @ r
    lam = 1e-3
    tiny = 1e-24 * n  # a noise-free fit: nothing left to reduce
    for _ in range(max_iterations):
        if cost <= tiny:
            break
        H = A.copy()
        H.flat[::7] = A.flat[::7] * (1.0 + lam) + 1e-12
        ok, step = cv2.solve(H, -g.reshape(6, 1), flags=cv2.DECOMP_CHOLESKY)
        if not ok:
            ok, step = cv2.solve(H, -g.reshape(6, 1), flags=cv2.DECOMP_SVD)
        step = np.asarray(step, dtype=np.float64).reshape(6)
        rv_new, tv_new = rv + step[:3], tv + step[3:]
        rot, trans = step[:3], step[3:]
        if (
            float(rot @ rot) < _STEP_TOL**2
            and float(trans @ trans) < (_STEP_TOL * (1.0 + abs(float(tv[2])))) ** 2
        ):
            # Near the minimum a step this small leaves an error far below it (quadratically so
            # for a zero-residual fit): take it without paying for one more residual evaluation.
            return rv_new, tv_new
        r_new, J_new = residual(rv_new, tv_new)
        cost_new = float(r_new @ r_new)
        if math.isfinite(cost_new) and cost_new < cost:
            decrease = cost - cost_new
            rv, tv, r, J, cost = rv_new, tv_new, r_new, J_new, cost_new
            A = J.T @ J
            g = J.T @ r
            lam *= 0.1
            if decrease <= 1e-12 * (cost + decrease):
                break
        else:
            lam *= 10.0
            if lam > 1e12:
                break
    return rv, tv


def _finish(
    corr: _Correspondences,
    rvec: NDArray[np.float64],
    tvec: NDArray[np.float64],
    inliers: NDArray[np.bool_],
    usable_idx: NDArray[np.intp],
    n_total: int,
    min_inliers: int,
    e2_all: NDArray[np.float64] | None = None,
) -> PnPResult:
    """The result for the pose ``(rvec, tvec)`` and its ``inliers`` (n,) among ``corr``, whose
    rows are ``usable_idx`` (n,) of the caller's ``n_total`` correspondences."""
    R = _rotation(rvec)
    t = tvec.reshape(3).copy()
    # a non-finite R or t makes these errors non-finite too: one check covers all three
    e2 = _sq_errors(corr.subset(inliers), R, t) if e2_all is None else e2_all[inliers]
    count = int(np.count_nonzero(inliers))
    if count < min_inliers:
        raise SolverFailed(f"PnP kept {count} inliers, fewer than min_inliers={min_inliers}")
    if not all_finite(e2):
        raise SolverFailed("PnP pose is non-finite or puts inlier points behind the camera")
    if usable_idx.size == n_total:
        mask = inliers.copy()
    else:
        mask = np.zeros(n_total, dtype=bool)
        mask[usable_idx[inliers]] = True
    return PnPResult(R, t, mask, float(np.sqrt(e2).sum()) / count, count)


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
) -> PnPResult:
    """Robust PnP: RANSAC over minimal 4-point EPnP solves, then weighted LM on the inliers.

    An all-points SQPnP solve is tried first; when every usable point is an inlier of it, RANSAC
    is skipped (the common case for clean keypoints). Otherwise hypotheses come from 4-point
    samples drawn (weighted by ``weights``, without replacement) with
    ``np.random.default_rng(seed)``, scored by MSAC, and the iteration count adapts to the best
    inlier ratio at ``confidence``.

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
        refine: run the weighted LM refinement (on by default).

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
    if not (reprojection_px > 0) or iterations < 1:
        raise ShapeError("reprojection_px must be > 0 and iterations >= 1", field="reprojection_px")
    usable_idx = _usable_indices(P_all, uv_all, w_all)
    n = usable_idx.size
    if n < 4:
        raise DegenerateInput(
            f"PnP needs at least 4 usable correspondences, got {n}", field="pts_obj_mm"
        )
    if n == n_total:
        corr = _Correspondences(P_all, uv_all, Km)
        w = w_all
    else:
        corr = _Correspondences(P_all[usable_idx], uv_all[usable_idx], Km)
        w = None if w_all is None else w_all[usable_idx]
    _check_spread(corr)
    P, uv = corr.P, corr.uv
    min_inliers = max(4, int(min_inliers))
    thr2 = float(reprojection_px) ** 2

    best: tuple[NDArray[np.float64], NDArray[np.float64]] | None = _solve(
        P, uv, Km, cv2.SOLVEPNP_SQPNP
    )
    best_cost = math.inf
    inliers = np.zeros(n, dtype=bool)
    if best is not None:
        e2 = _sq_errors(corr, _rotation(best[0]), best[1])
        inliers = e2 < thr2
        best_cost = float(np.minimum(e2, thr2).sum())

    if not inliers.all() and n > _SAMPLE:
        rng = np.random.default_rng(seed)
        needed = adaptive_iterations(inliers.sum() / n, _SAMPLE, confidence, iterations)
        done = 0
        while done < min(needed, iterations):
            m = min(_CHUNK, iterations - done)
            keys = np.log(rng.random((m, n)))
            if w is not None:
                # Efraimidis-Spirakis: the largest u^(1/w) are a weighted sample, no replacement.
                keys = keys / w
            samples = np.argpartition(-keys, _SAMPLE - 1, axis=1)[:, :_SAMPLE]
            Rs, ts = [], []
            for s in samples:
                sol = _solve(P[s], uv[s], Km, cv2.SOLVEPNP_EPNP)
                if sol is not None:
                    Rs.append(_rotation(sol[0]))
                    ts.append(sol)
            done += m
            if not Rs:
                continue
            e2b = _sq_errors_batch(corr, np.stack(Rs), np.stack([s[1] for s in ts]))
            costs = np.minimum(e2b, thr2).sum(axis=1)
            h = int(np.argmin(costs))
            if costs[h] < best_cost:
                best_cost = float(costs[h])
                best = ts[h]
                inliers = e2b[h] < thr2
                needed = adaptive_iterations(inliers.sum() / n, _SAMPLE, confidence, iterations)

    if best is None or inliers.sum() < min_inliers:
        raise SolverFailed(
            f"PnP-RANSAC found no pose with {min_inliers} inliers within {reprojection_px} px"
        )
    rvec, tvec = best
    e2_final: NDArray[np.float64] | None = None
    if refine:
        for _ in range(2):  # refine, re-select inliers, refine once more if the set changed
            sw = None if w is None else np.sqrt(w[inliers])
            rvec, tvec = _lm_refine(corr.subset(inliers), rvec, tvec, sqrt_w=sw)
            e2_final = _sq_errors(corr, _rotation(rvec), tvec)
            new = e2_final < thr2
            if np.array_equal(new, inliers):
                break
            if np.count_nonzero(new) < min_inliers:
                break  # keep the refined set
            inliers = new
    return _finish(corr, rvec, tvec, inliers, usable_idx, n_total, min_inliers, e2_final)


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
    R0 = np.asarray(init.R_cam_from_obj, dtype=np.float64)
    rvec0 = np.asarray(cv2.Rodrigues(R0)[0], dtype=np.float64).reshape(3)
    corr = _Correspondences(P_all[idx], uv_all[idx], Km)
    _check_spread(corr)
    rvec, tvec = _lm_refine(
        corr, rvec0, np.asarray(init.t_cam_from_obj_mm, np.float64), whiten=W_all[idx]
    )
    return _finish(corr, rvec, tvec, np.ones(idx.size, dtype=bool), idx, n_total, 4)
