"""Rigid (and similarity) alignment of 3D point sets: Kabsch, Umeyama, and RANSAC around them.

All functions fit ``dst ~= scale * R @ src + t`` for corresponding rows of ``src`` and ``dst``;
the two sets share one length unit (mm by convention: ``t`` and ``rmse`` come back in it). For the
pose models, ``src`` are object-frame keypoints (``pts_obj_mm``) and ``dst`` their camera-frame
estimates, so ``R`` is ``R_cam_from_obj`` and ``t`` is ``t_cam_from_obj``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.errors import DegenerateInput, ShapeError, SolverFailed
from service.geometry._guards import as_points, as_weights, require_finite_pose
from service.geometry._jit import kernel, kernel_array
from service.geometry.ransac import adaptive_iterations

__all__ = ["RigidFit", "kabsch", "umeyama", "fit_rigid_ransac", "warm_up"]

_RANK_RATIO = 1e-9  # second singular value of the cross-covariance below this * first: rank <= 1
_CHUNK = 64  # RANSAC hypotheses fitted and scored at once
_SAMPLE = 3  # points of a minimal rigid or similarity fit


@dataclass(frozen=True)
class RigidFit:
    """A fitted transform ``dst ~= scale * R @ src + t``.

    Attributes:
        R: (3, 3) float64 rotation (``det R = +1``), src frame -> dst frame.
        t: (3,) float64 translation, the points' unit (mm by convention).
        scale: similarity scale (1.0 for a rigid fit).
        rmse: root mean square residual over the inliers (weighted when weights are given),
            the points' unit.
        inlier_mask: (N,) bool over the input rows.
        num_inliers: number of True entries of ``inlier_mask``.
    """

    R: NDArray[np.float64]
    t: NDArray[np.float64]
    scale: float
    rmse: float
    inlier_mask: NDArray[np.bool_]
    num_inliers: int


def _check_pair(src: ArrayLike, dst: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    S = as_points(src, 3, "src")
    D = as_points(dst, 3, "dst")
    if S.shape[0] != D.shape[0]:
        raise ShapeError(f"src has {S.shape[0]} rows but dst has {D.shape[0]}", field="dst")
    return S, D


def _fit(
    S: NDArray[np.float64], D: NDArray[np.float64], w: NDArray[np.float64] | None, with_scale: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64], float, float]:
    """Weighted least-squares similarity/rigid fit; returns ``(R, t, scale, rmse)``."""
    n = S.shape[0]
    if w is None:
        wsum = float(n)
        mu_s = S.sum(axis=0) / wsum
        mu_d = D.sum(axis=0) / wsum
        Sc = S - mu_s
        Dc = D - mu_d
        H = Sc.T @ Dc
    else:
        wsum = float(w.sum())
        mu_s = (w @ S) / wsum
        mu_d = (w @ D) / wsum
        Sc = S - mu_s
        Dc = D - mu_d
        H = Sc.T @ (Dc * w[:, None])
    sv_arr, U, Vt = cv2.SVDecomp(H)
    sv = sv_arr.ravel().tolist()
    if not sv[0] > 0 or sv[1] < _RANK_RATIO * sv[0]:
        raise DegenerateInput(
            "points are collinear or coincide: rotation is undetermined", field="src"
        )
    V = Vt.T
    R = V @ U.T
    flip = cv2.determinant(R) < 0
    if flip:  # a reflection fits better: take the closest proper rotation instead
        V[:, 2] = -V[:, 2]
        R = V @ U.T
    scale = 1.0
    if with_scale:
        var_s = float((Sc * Sc).sum()) if w is None else float(w @ (Sc * Sc).sum(axis=1))
        scale = (sv[0] + sv[1] + (-sv[2] if flip else sv[2])) / var_s
    # residuals are translation-invariant: use the centred sets
    if with_scale:
        t = mu_d - scale * (R @ mu_s)
        res = scale * (Sc @ R.T) - Dc
    else:
        t = mu_d - R @ mu_s
        res = Sc @ R.T
        res -= Dc
    if w is None:
        mse = float(np.vdot(res, res)) / n
    else:
        mse = float(w @ np.einsum("ij,ij->i", res, res)) / wsum
    return R, t, float(scale), math.sqrt(max(mse, 0.0))


def _weights_or_none(
    weights: ArrayLike | None, n: int
) -> tuple[NDArray[np.float64] | None, NDArray[np.bool_]]:
    w = as_weights(weights, n)
    if w is None:
        return None, np.ones(n, dtype=bool)
    usable = w > 0  # NaN compares False
    return w, usable


def kabsch(src: ArrayLike, dst: ArrayLike, weights: ArrayLike | None = None) -> RigidFit:
    """Weighted least-squares rigid fit ``dst ~= R @ src + t`` (Kabsch, reflection-safe).

    Args:
        src: (N, 3) source points (e.g. object frame), any length unit.
        dst: (N, 3) corresponding target points (e.g. camera frame), same unit.
        weights: optional (N,) weights >= 0; rows with weight 0 or NaN are ignored.

    Returns:
        :class:`RigidFit` with ``scale = 1``; every used row is an inlier.

    Raises:
        ShapeError: wrong shapes, non-finite points, negative weights.
        DegenerateInput: fewer than 3 usable rows, or collinear/coincident points.
    """
    return _closed_form(src, dst, weights, with_scale=False)


def umeyama(
    src: ArrayLike, dst: ArrayLike, weights: ArrayLike | None = None, *, with_scale: bool = True
) -> RigidFit:
    """Weighted least-squares similarity fit ``dst ~= scale * R @ src + t`` (Umeyama 1991).

    Same arguments and errors as :func:`kabsch`; ``with_scale=False`` gives the Kabsch fit.
    """
    return _closed_form(src, dst, weights, with_scale=with_scale)


def _closed_form(
    src: ArrayLike, dst: ArrayLike, weights: ArrayLike | None, *, with_scale: bool
) -> RigidFit:
    S, D = _check_pair(src, dst)
    n = S.shape[0]
    w, usable = _weights_or_none(weights, n)
    if w is not None and not usable.all():
        S, D, w = S[usable], D[usable], w[usable]
    if S.shape[0] < 3:
        raise DegenerateInput(
            f"a rigid fit needs at least 3 usable points, got {S.shape[0]}", field="src"
        )
    R, t, scale, rmse = _fit(S, D, w, with_scale)
    require_finite_pose(R, t, "the rigid fit")
    return RigidFit(R, t, scale, rmse, usable, int(S.shape[0]))


def _batch_fit(
    Ss: NDArray[np.float64], Ds: NDArray[np.float64], with_scale: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Fit H minimal samples at once: ``Ss, Ds (H, 3, 3)`` -> ``R, t, s, ok`` (H-stacked)."""
    mu_s = Ss.mean(axis=1)
    mu_d = Ds.mean(axis=1)
    Sc = Ss - mu_s[:, None, :]
    Dc = Ds - mu_d[:, None, :]
    Hm = np.matmul(Sc.transpose(0, 2, 1), Dc)
    U, sv, Vt = np.linalg.svd(Hm)
    V = Vt.transpose(0, 2, 1)
    d = np.sign(np.linalg.det(np.matmul(V, U.transpose(0, 2, 1))))
    d[d == 0] = 1.0
    V[:, :, 2] *= d[:, None]
    R = np.matmul(V, U.transpose(0, 2, 1))
    ok = sv[:, 1] > _RANK_RATIO * sv[:, 0]
    if with_scale:
        var_s = (Sc * Sc).sum(axis=(1, 2))
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (sv[:, 0] + sv[:, 1] + d * sv[:, 2]) / var_s
        ok &= np.isfinite(s) & (s > 0)
    else:
        s = np.ones(Ss.shape[0])
    t = mu_d - s[:, None] * np.einsum("hij,hj->hi", R, mu_s)
    return R, t, s, ok


def fit_rigid_ransac(
    src: ArrayLike,
    dst: ArrayLike,
    *,
    inlier_threshold: float,
    iterations: int = 200,
    seed: int = 0,
    with_scale: bool = False,
    weights: ArrayLike | None = None,
    confidence: float = 0.999,
) -> RigidFit:
    """Robust ``dst ~= scale * R @ src + t``: RANSAC over 3-point fits, then a least-squares refit.

    Hypotheses are fitted and scored in vectorised batches (stacked SVDs, every hypothesis against
    every point at once), scored by MSAC (truncated squared error), and the number of hypotheses
    adapts to the best inlier ratio at ``confidence``; samples are drawn with
    ``np.random.default_rng(seed)``, weighted by ``weights`` when given. The winner is refitted on
    its inliers (:func:`kabsch` / :func:`umeyama`, weighted), the inliers re-selected and the fit
    repeated once if they changed.

    Args:
        src: (N, 3) source points, e.g. object-frame keypoints, mm.
        dst: (N, 3) corresponding target points, e.g. camera-frame keypoints, mm.
        inlier_threshold: largest residual ``|scale R src + t - dst|`` of an inlier, the points'
            unit (mm).
        iterations: maximum number of hypotheses.
        seed: sampling seed (the result is deterministic for a seed).
        with_scale: fit a similarity (Umeyama, e.g. NOCS) instead of a rigid transform.
        weights: optional (N,) weights >= 0 (sampling probability and refit weight); 0/NaN: unused.
        confidence: RANSAC stopping confidence.

    Returns:
        :class:`RigidFit`; ``rmse`` is over the final inliers.

    Raises:
        ShapeError: wrong shapes, non-finite points, negative weights.
        DegenerateInput: fewer than 3 usable rows, or all of them collinear.
        SolverFailed: no hypothesis has 3 inliers.
    """
    S_all, D_all = _check_pair(src, dst)
    n_total = S_all.shape[0]
    if not (inlier_threshold > 0) or iterations < 1:
        raise ShapeError(
            "inlier_threshold must be > 0 and iterations >= 1", field="inlier_threshold"
        )
    w_all, usable = _weights_or_none(weights, n_total)
    idx = np.flatnonzero(usable)
    n = idx.size
    if n < 3:
        raise DegenerateInput(f"a rigid fit needs at least 3 usable points, got {n}", field="src")
    S, D = (S_all, D_all) if n == n_total else (S_all[idx], D_all[idx])
    # writable C-ordered: the layout the compiled scoring was warmed up for
    S, D = kernel_array(S), kernel_array(D)
    w = None if w_all is None else w_all[idx]
    thr2 = float(inlier_threshold) ** 2
    rng = np.random.default_rng(seed)
    p = None if w is None else w / w.sum()

    best_cost = math.inf
    best_inliers: NDArray[np.bool_] | None = None
    needed = iterations
    done = 0
    any_valid = False
    while done < min(needed, iterations):
        m = min(_CHUNK, iterations - done)
        done += m
        if p is None:
            samples = rng.integers(0, n, size=(m, _SAMPLE))
        else:
            samples = rng.choice(n, size=(m, _SAMPLE), p=p)
        distinct = (
            (samples[:, 0] != samples[:, 1])
            & (samples[:, 0] != samples[:, 2])
            & (samples[:, 1] != samples[:, 2])
        )
        samples = samples[distinct]
        if samples.shape[0] == 0:
            continue
        R, t, s, ok = _batch_fit(S[samples], D[samples], with_scale)
        if not ok.any():
            continue
        any_valid = True
        R, t, s = R[ok], t[ok], s[ok]
        h, cost = _best_hypothesis(S, D, R, t, s, thr2, best_cost)
        if h >= 0:
            best_cost = cost
            res = s[h] * (S @ R[h].T) + t[h] - D
            best_inliers = np.einsum("nk,nk->n", res, res) < thr2
            ratio = float(best_inliers.mean())
            needed = adaptive_iterations(ratio, _SAMPLE, confidence, iterations)
    if not any_valid:
        raise DegenerateInput(
            "every 3-point sample is collinear: the points are degenerate", field="src"
        )
    if best_inliers is None or best_inliers.sum() < 3:
        raise SolverFailed(f"RANSAC found no fit with 3 inliers within {inlier_threshold}")

    inliers = best_inliers
    for _ in range(3):
        wi = None if w is None else w[inliers]
        try:
            R1, t1, s1, rmse = _fit(S[inliers], D[inliers], wi, with_scale)
        except DegenerateInput as exc:
            raise SolverFailed("the RANSAC inliers are collinear") from exc
        res = s1 * (S @ R1.T) + t1 - D
        new = np.einsum("nk,nk->n", res, res) < thr2
        if np.array_equal(new, inliers) or new.sum() < 3:
            break
        inliers = new
    mask = np.zeros(n_total, dtype=bool)
    mask[idx[inliers]] = True
    require_finite_pose(R1, t1, "the RANSAC rigid fit")
    return RigidFit(R1, t1, s1, rmse, mask, int(inliers.sum()))


@kernel
def _best_hypothesis(
    S: NDArray[np.float64],
    D: NDArray[np.float64],
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    s: NDArray[np.float64],
    thr2: float,
    bound: float,
) -> tuple[int, float]:
    """The first of the hypotheses ``s[h] R[h] S + t[h]`` (H of them) with the lowest MSAC cost
    ``sum_i min(|s R S_i + t - D_i|^2, thr2)`` under ``bound``, and that cost; (-1, bound) when
    none is under it. A hypothesis stops being scored once its partial cost reaches the best so
    far; a non-finite one is never chosen."""
    best_h, best = -1, bound
    for h in range(R.shape[0]):
        sc = s[h]
        r00, r01, r02 = R[h, 0, 0], R[h, 0, 1], R[h, 0, 2]
        r10, r11, r12 = R[h, 1, 0], R[h, 1, 1], R[h, 1, 2]
        r20, r21, r22 = R[h, 2, 0], R[h, 2, 1], R[h, 2, 2]
        t0, t1, t2 = t[h, 0], t[h, 1], t[h, 2]
        cost = 0.0
        for i in range(S.shape[0]):
            x, y, z = S[i, 0], S[i, 1], S[i, 2]
            dx = sc * (r00 * x + r01 * y + r02 * z) + t0 - D[i, 0]
            dy = sc * (r10 * x + r11 * y + r12 * z) + t1 - D[i, 1]
            dz = sc * (r20 * x + r21 * y + r22 * z) + t2 - D[i, 2]
            e2 = dx * dx + dy * dy + dz * dz
            if e2 < thr2:
                cost += e2
            elif e2 >= thr2:
                cost += thr2
            else:  # NaN: a non-finite hypothesis
                cost = np.nan
                break
            if cost >= best:
                break
        if cost < best:
            best_h, best = h, cost
    return best_h, best


def warm_up() -> None:
    """Compile (or load from numba's cache) the hypothesis scoring, for the float64 arrays
    :func:`fit_rigid_ransac` passes."""
    S = np.random.default_rng(0).normal(size=(8, 3))
    R = np.repeat(np.eye(3)[None], 2, axis=0)
    _best_hypothesis(S, S + 1.0, R, np.ones((2, 3)), np.ones(2), 1.0, math.inf)
