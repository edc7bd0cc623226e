"""Point-to-plane ICP refinement of a model pose against observed depth: points or an image.

The model points are in the object frame and the observed points in the camera frame, both in
**millimetres**; the pose maps object to camera: ``x_cam = R @ x_obj + t_mm``.

Point-to-plane (Chen & Medioni 1991) minimises the distances of the posed model points to the
tangent planes at their observed partners, the planes taken from the model's normals at the
current pose: a surface may slide along itself, so two different samplings of one surface (a
model's point sample and a depth image) do not hold each other back as they do under
point-to-point ICP, which needs 20-35 iterations from 1-2 degrees off where this needs about ten
(a few of them on a 500-point subset). The nearest-neighbour queries are most of the cost; once
the updates are small, a cache (:class:`_NearestCache`) re-queries only the points whose nearest
observed points may have changed, and gives exactly the answers of a full query.
:func:`refine_icp` takes any observed point set; :func:`refine_icp_depth` takes the depth image
itself and finds partners through its pixel grid, with no tree (what the service uses).

Only the camera-facing side of an object is visible in depth. Callers should pass the model's
visible-side points (e.g. those whose normals face the camera at the initial pose) when they can;
otherwise the back-side points find no partner within ``max_distance_mm`` (or the worst
``trim_fraction`` of matches is dropped), which keeps them from pulling the fit, at the price of
a lower ``fitness``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from service.errors import DegenerateInput, ShapeError, SolverFailed
from service.geometry._guards import (
    as_intrinsics,
    as_matrix,
    as_points,
    as_vector,
    require_finite_pose,
)
from service.geometry._jit import kernel
from service.geometry.normals import estimate_normals
from service.geometry.pnp_kernels import rotation_matrix, solve6

__all__ = ["IcpResult", "refine_icp", "refine_icp_depth", "warm_up"]

_COARSE_POINTS = 500  # model points per coarse iteration (large models only)
# Switch to all points once an update moves points less than this (or 3 x the tolerance): the
# coarse subset's own optimum lies ~0.2 deg from the full one, so converging it further is lost.
_COARSE_SWITCH_MM = 0.3
# Once the updates are small, a model point's partner is the weighted mean of its nearest
# observed points (up to this many within max_distance_mm; _NearestCache.partners): a local
# average of the noisy depth surface that moves smoothly with the model. A single nearest point
# jumps from one noisy point to the next as the model moves, and ICP then jitters by a few um
# (above the default tolerance) for tens of iterations on 0.5 mm depth noise.
_PARTNERS = 3
_DAMPING = 1e-9  # times trace(J^T J): leaves directions the planes do not fix (sliding) alone


@dataclass(frozen=True)
class IcpResult:
    """The refined camera-from-object pose.

    Attributes:
        R: (3, 3) float64 rotation, object -> camera (``R_cam_from_obj``).
        t_mm: (3,) float64 translation, object -> camera, mm.
        fitness: fraction of model points with an observed point within ``max_distance_mm`` at the
            final pose.
        rmse_mm: RMS distance of those correspondences (point to point), mm.
        iterations: number of ICP iterations run.
        converged: True when the pose update fell below ``tolerance_mm`` before the iteration cap.
    """

    R: NDArray[np.float64]
    t_mm: NDArray[np.float64]
    fitness: float
    rmse_mm: float
    iterations: int
    converged: bool


def refine_icp(
    pts_model_mm: ArrayLike,
    pts_observed_mm: ArrayLike,
    R_init: ArrayLike,
    t_init_mm: ArrayLike,
    *,
    max_distance_mm: float = 20.0,
    iterations: int = 30,
    trim_fraction: float = 0.1,
    tolerance_mm: float = 1e-3,
    normals_model: ArrayLike | None = None,
) -> IcpResult:
    """Refine ``(R_init, t_init_mm)`` by point-to-plane ICP of the model onto the observed points.

    A KD-tree (``scipy.spatial.cKDTree``) is built once on the observed points. Each iteration
    transforms the model (and its normals) by the current pose, matches each model point to its
    nearest observed point, keeps matches within ``max_distance_mm``, drops the worst
    ``trim_fraction`` of those (by distance), and updates the pose by the Gauss-Newton step on
    the point-to-plane distances ``(R p + t - q) . R n`` (rotation about the model's centroid).
    The partner ``q`` is the nearest observed point while the updates are large, then the mean
    of the 3 nearest within ``max_distance_mm`` weighted by ``1 / d^2`` (a local average of the
    depth noise, see ``_PARTNERS``). A model of over 1000 points runs on an evenly strided
    500-point subset until an update moves points less than 0.3 mm. It stops when the largest
    displacement of a model point caused by the update is below ``tolerance_mm``.

    Args:
        pts_model_mm: (M, 3) model points, object frame, mm (visible side preferred, see module).
        pts_observed_mm: (N, 3) observed points, camera frame, mm (e.g. back-projected depth x
            1000).
        R_init: (3, 3) initial rotation, object -> camera.
        t_init_mm: (3,) initial translation, object -> camera, mm.
        max_distance_mm: largest correspondence distance, mm.
        iterations: iteration cap.
        trim_fraction: fraction in [0, 1) of the farthest correspondences dropped per iteration.
        tolerance_mm: convergence threshold on the update's largest point displacement, mm.
        normals_model: optional (M, 3) unit normals of the model points, object frame (sign
            free), e.g. computed once per object with
            :func:`service.geometry.normals.estimate_normals`; estimated here when not given
            (about as long as the iterations for a 2000-point model).

    Returns:
        :class:`IcpResult`.

    Raises:
        ShapeError: wrong shapes or parameters.
        DegenerateInput: fewer than 3 model or observed points.
        SolverFailed: fewer than 3 correspondences within ``max_distance_mm`` at some iteration.
    """
    Pm = as_points(pts_model_mm, 3, "pts_model_mm")
    Po = as_points(pts_observed_mm, 3, "pts_observed_mm")
    R = as_matrix(R_init, (3, 3), "R_init")
    t = as_vector(t_init_mm, 3, "t_init_mm")
    _check_params(max_distance_mm, iterations, trim_fraction)
    if Pm.shape[0] < 3 or Po.shape[0] < 3:
        raise DegenerateInput(
            "ICP needs at least 3 model and 3 observed points", field="pts_observed_mm"
        )
    if normals_model is None:
        Nm = estimate_normals(Pm)
    else:
        Nm = _as_normals(normals_model, Pm)
    tree = cKDTree(Po)
    # Coarse to fine: iterate on an evenly strided subset of a large model until the updates get
    # small, then on every point; the nearest-neighbour queries are most of the cost, and once
    # the updates are small a cache answers most of them (exactly, see _NearestCache).
    stride = max(1, Pm.shape[0] // _COARSE_POINTS) if Pm.shape[0] > 2 * _COARSE_POINTS else 1
    switch_mm = max(_COARSE_SWITCH_MM, 3.0 * tolerance_mm)
    # the compiled step takes C-contiguous arrays (numba compiles one version per layout)
    Nm, R, t = np.ascontiguousarray(Nm), np.ascontiguousarray(R), np.ascontiguousarray(t)
    P_cur, N_cur = Pm[::stride], np.ascontiguousarray(Nm[::stride])
    centroid = Pm.mean(axis=0)
    radius = math.sqrt(float(((Pm - centroid) ** 2).sum(axis=1).max()))
    cache: _NearestCache | None = None  # on every model point, once the updates are small
    converged = False
    it = 0
    while it < iterations:
        it += 1
        X = P_cur @ R.T + t
        if cache is None:
            dist, nn = tree.query(X, k=1, distance_upper_bound=max_distance_mm)
            partners = Po[np.minimum(nn, Po.shape[0] - 1)]  # rows beyond the bound: unused
        else:
            dist, partners = cache.partners(X)
        close = np.flatnonzero(np.isfinite(dist))
        if close.size < 3:
            raise SolverFailed(
                f"ICP: only {close.size} model points within {max_distance_mm} mm "
                f"of the observed points",
                field="pts_observed_mm",
            )
        R, t, move = _trimmed_step(
            R, t, X, partners, N_cur, dist, close, trim_fraction, centroid, radius
        )
        if stride == 1 and move < tolerance_mm:
            converged = True
            break
        if move < switch_mm and cache is None:
            stride, P_cur, N_cur = 1, Pm, Nm
            cache = _NearestCache(Po, tree, max_distance_mm, _PARTNERS)
    X = Pm @ R.T + t
    if cache is None:
        dist, _ = tree.query(X, k=1, distance_upper_bound=max_distance_mm)
    else:
        dist, _ = cache.partners(X)
    ok = np.isfinite(dist)
    fitness = float(ok.mean())
    rmse = float(np.sqrt(np.mean(dist[ok] ** 2))) if ok.any() else math.inf
    require_finite_pose(R, t, "ICP")
    return IcpResult(R, t, fitness, rmse, it, converged)


def refine_icp_depth(
    pts_model_mm: ArrayLike,
    normals_model: ArrayLike,
    depth_mm: ArrayLike,
    K: ArrayLike,
    R_init: ArrayLike,
    t_init_mm: ArrayLike,
    *,
    max_distance_mm: float = 20.0,
    iterations: int = 30,
    trim_fraction: float = 0.1,
    tolerance_mm: float = 0.1,
    search_px: int = 1,
) -> IcpResult:
    """Refine ``(R_init, t_init_mm)`` by point-to-plane ICP against a depth image, matching
    through the image grid instead of a search tree (projective data association with a local
    search, as RGB-D odometry does).

    Each iteration projects the posed model points into the image and takes as each one's
    partner the nearest back-projected depth point among the ``(2 search_px + 1)^2`` pixels
    around its own; partners farther than ``max_distance_mm`` are dropped, then the worst
    ``trim_fraction``, and the pose takes the Gauss-Newton step on the point-to-plane distances,
    as :func:`refine_icp`. Pure projection (the pixel under the point only) lets a pose slide
    sideways by millimetres: grazing faces, whose normals are what fixes the lateral position,
    are the ones it pairs worst; the small search removes that (within 0.15 mm of the pose on a
    noise-free box scene where pure projection stayed 2-3 mm off) at the cost of a gather of
    9 pixels per point, and no tree to build. Use it when the depth image is at hand (a
    request's); :func:`refine_icp` is for unorganised point sets.

    Args:
        pts_model_mm: (M, 3) model points, object frame, mm (visible side preferred, see module).
        normals_model: (M, 3) their unit normals, object frame (sign free).
        depth_mm: (H, W) depth along the camera's z axis, mm; 0, negative or NaN: no
            measurement.
        K: (3, 3) pinhole intrinsics of the depth image (registered to the colour image).
        R_init: (3, 3) initial rotation, object -> camera.
        t_init_mm: (3,) initial translation, object -> camera, mm.
        max_distance_mm: largest correspondence distance, mm.
        iterations: iteration cap.
        trim_fraction: fraction in [0, 1) of the farthest correspondences dropped per iteration.
        tolerance_mm: convergence threshold on the update's largest point displacement, mm (0.1 mm
            by default: a hundredth of the ADD threshold of the smallest LM-O object).
        search_px: half-width of the pixel window searched around each projected point.

    Returns:
        :class:`IcpResult` (``fitness`` and ``rmse_mm`` over the point-to-partner distances at
        the final pose).

    Raises:
        ShapeError: wrong shapes or parameters.
        DegenerateInput: fewer than 3 model points.
        SolverFailed: fewer than 3 correspondences within ``max_distance_mm`` at some iteration.
    """
    Pm = as_points(pts_model_mm, 3, "pts_model_mm")
    Nm = _as_normals(normals_model, Pm)
    D = np.asarray(depth_mm)
    if D.ndim != 2 or D.shape[0] < 2 or D.shape[1] < 2:
        raise ShapeError(f"depth_mm must be (H, W), got shape {D.shape}", field="depth")
    Km = as_intrinsics(K)
    R = as_matrix(R_init, (3, 3), "R_init")
    t = as_vector(t_init_mm, 3, "t_init_mm")
    _check_params(max_distance_mm, iterations, trim_fraction)
    if not 0 <= search_px <= 8:
        raise ShapeError(f"search_px must be in 0..8, got {search_px}", field="search_px")
    if Pm.shape[0] < 3:
        raise DegenerateInput("ICP needs at least 3 model points", field="pts_model_mm")
    surface = _DepthSurface(D, Km, search_px)
    centroid = Pm.mean(axis=0)
    radius = math.sqrt(float(((Pm - centroid) ** 2).sum(axis=1).max()))
    R, t, it, converged, short = _depth_icp_loop(
        surface.grid,
        np.ascontiguousarray(Pm),
        np.ascontiguousarray(Nm),
        np.ascontiguousarray(R),
        np.ascontiguousarray(t),
        float(max_distance_mm),
        int(iterations),
        float(trim_fraction),
        float(tolerance_mm),
        centroid,
        radius,
    )
    if short >= 0:
        raise SolverFailed(
            f"ICP: only {short} model points within {max_distance_mm} mm of the depth",
            field="depth",
        )
    dist, _ = surface.partners(Pm @ R.T + t)
    ok = dist <= max_distance_mm  # a point with no depth around has its partner 1e9 mm away
    fitness = float(ok.mean())
    rmse = float(np.sqrt(np.mean(dist[ok] ** 2))) if ok.any() else math.inf
    require_finite_pose(R, t, "ICP")
    return IcpResult(R, t, fitness, rmse, it, converged)


_FAR_MM = 1e9  # where a pixel has no depth: a point no model point is ever matched to


class _DepthSurface:
    """The depth image as back-projected points on its pixel grid, searched around each query
    point's own pixel."""

    def __init__(self, depth_mm: NDArray[Any], K: NDArray[np.float64], radius_px: int) -> None:
        D = np.asarray(depth_mm, dtype=np.float64)
        h, w = D.shape
        fx, skew, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
        y_n = (np.arange(h, dtype=np.float64) - cy) / fy
        x_n = (np.arange(w, dtype=np.float64)[None, :] - cx - skew * y_n[:, None]) / fx
        valid = np.isfinite(D) & (D > 0)
        # each pixel's point on a grid padded by a band of 2 r + 1 empty pixels, so that a
        # window around any pixel of the image, or around the band's corner pixel (r, r), where
        # points outside the image are sent, stays on the grid
        pad = 2 * radius_px + 1
        wp = w + 2 * pad
        planes = []  # x, y, z of each pixel's point, each flattened: one gather per coordinate
        for coord in (x_n * D, np.broadcast_to(y_n[:, None], D.shape) * D, D):
            plane = np.full((h + 2 * pad, wp), _FAR_MM)
            plane[pad : pad + h, pad : pad + w] = np.where(valid, coord, _FAR_MM)
            planes.append(plane.reshape(-1))
        nowhere = radius_px * wp + radius_px  # the band's pixel (r, r)
        dv, du = np.mgrid[-radius_px : radius_px + 1, -radius_px : radius_px + 1]
        offsets = (dv * wp + du).reshape(-1)  # the searched window, as flat index steps
        # the grid and camera as the compiled kernels (_depth_partners) take them
        self.grid: tuple[Any, ...] = (
            *planes, h, w, wp, pad, nowhere, offsets,
            float(fx), float(skew), float(cx), float(fy), float(cy),
        )  # fmt: skip

    def partners(self, X: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(dist, partners)`` for camera-frame points ``X`` (m, 3), mm: each point's nearest
        depth point among the pixels around the one it projects to, and the distance to it;
        a point with none (outside the image, no depth around) gets a partner ~1e9 mm away."""
        dist = np.empty(X.shape[0])
        q = np.empty((X.shape[0], 3))
        _depth_partners(np.ascontiguousarray(X, dtype=np.float64), self.grid, dist, q)
        return dist, q


@kernel
def _depth_partners(
    X: NDArray[np.float64], grid: tuple[Any, ...], dist: NDArray[np.float64], q: NDArray[np.float64]
) -> None:
    """Fill ``dist`` (m,) and ``q`` (m, 3) as :meth:`_DepthSurface.partners` returns them: the
    nearest of the ``grid``'s points ``(xs, ys, zs)`` (flattened, padded by ``pad``, ``wp``
    wide) among the ``offsets`` around the pixel each point of ``X`` projects to (``nowhere``
    for a point behind the camera or outside the ``h`` x ``w`` image); the first of equals
    wins."""
    xs, ys, zs, h, w, wp, pad, nowhere, offsets, fx, skew, cx, fy, cy = grid
    for i in range(X.shape[0]):
        x0, x1, x2 = X[i, 0], X[i, 1], X[i, 2]
        centre = nowhere
        if x2 > 0.0:
            yn = x1 / x2
            # pixel centres at integer coordinates, as service.geometry.backproject has them
            u = np.rint((x0 / x2) * fx + yn * skew + cx)
            v = np.rint(yn * fy + cy)
            if u >= 0.0 and v >= 0.0 and u < w and v < h:
                centre = (int(v) + pad) * wp + (int(u) + pad)
        best, pick = np.inf, centre + offsets[0]
        for o in offsets:
            j = centre + o
            dx, dy, dz = xs[j] - x0, ys[j] - x1, zs[j] - x2
            d2 = dx * dx
            d2 += dy * dy
            d2 += dz * dz
            if d2 < best:
                best, pick = d2, j
        dist[i] = math.sqrt(best)
        q[i, 0], q[i, 1], q[i, 2] = xs[pick], ys[pick], zs[pick]


@kernel
def _depth_icp_loop(
    grid: tuple[Any, ...],
    Pm: NDArray[np.float64],
    Nm: NDArray[np.float64],
    R0: NDArray[np.float64],
    t0: NDArray[np.float64],
    max_distance_mm: float,
    iterations: int,
    trim_fraction: float,
    tolerance_mm: float,
    centroid: NDArray[np.float64],
    radius: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], int, bool, int]:
    """The iterations of :func:`refine_icp_depth`: ``(R, t, iterations, converged, short)``,
    ``short`` >= 0 (the number of close points) where fewer than 3 were close (-1 otherwise)."""
    m = Pm.shape[0]
    R, t = R0.copy(), t0.copy()
    X = np.empty((m, 3))
    dist = np.empty(m)
    q = np.empty((m, 3))
    it = 0
    while it < iterations:
        it += 1
        for i in range(m):
            for a in range(3):
                X[i, a] = R[a, 0] * Pm[i, 0] + R[a, 1] * Pm[i, 1] + R[a, 2] * Pm[i, 2] + t[a]
        _depth_partners(X, grid, dist, q)
        close = np.flatnonzero(dist <= max_distance_mm)
        if close.size < 3:
            return R, t, it, False, close.size
        R, t, move = _trimmed_step(R, t, X, q, Nm, dist, close, trim_fraction, centroid, radius)
        if move < tolerance_mm:
            return R, t, it, True, -1
    return R, t, it, False, -1


class _NearestCache:
    """The exact ``k`` nearest observed points within ``max_distance_mm`` of each of a fixed set
    of moving points, re-queried only where they may have changed.

    A query finds each point's ``k + 1`` nearest observed points within a slightly larger bound
    ``B``. While a point has moved less than ``(d_k+1 - d_k) / 2`` from where it was queried,
    its ``k`` nearest cannot have changed (triangle inequality); where fewer than ``k + 1`` are
    within ``B``, while it has moved less than ``B - max_distance_mm`` no other can have come
    within ``max_distance_mm``. Only the other points are queried again. Near convergence the
    updates are far smaller than the gaps between observed points, so most of the KD-tree work
    is skipped, and the answers are those of a fresh query.
    """

    def __init__(
        self, Po: NDArray[np.float64], tree: cKDTree, max_distance_mm: float, k: int
    ) -> None:
        self._tree, self._max, self._k = tree, max_distance_mm, k
        # the observed points, and far away in the last row: where a query finds fewer than k
        self._Po = np.vstack([Po, np.full((1, 3), 1e30)])
        self._bound = max_distance_mm + max(1.0, 0.1 * max_distance_mm)
        self._ref = np.empty((0, 3))  # positions at the last query of each point
        self._Q = np.empty((0, k, 3))  # its k nearest observed points
        self._slack2 = np.empty(0)  # squared distance it may move before a new query
        self._eps2 = (1e-6 * max_distance_mm) ** 2  # keeps the weight of a zero distance finite

    def _query(self, X: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        k = self._k
        d, nn = self._tree.query(X, k=k + 1, distance_upper_bound=self._bound)
        last, beyond = d[:, k - 1], d[:, k]
        with np.errstate(invalid="ignore"):  # inf - inf where fewer than k + 1 were found
            slack = np.where(np.isfinite(beyond), 0.5 * (beyond - last), self._bound - self._max)
        return self._Po[nn[:, :k]], slack * slack

    def partners(self, X: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(dist, partners)`` for the points ``X`` (m, 3) (always the same m points, moved):
        the distance to the nearest observed point (``inf`` when none is within
        ``max_distance_mm``, as ``cKDTree.query`` with ``distance_upper_bound``) and the (m, 3)
        partner of each, the mean of its ``k`` nearest within ``max_distance_mm`` weighted by
        ``1 / d^2`` (so the weights change continuously as the point moves, and a coincident
        observed point takes all the weight); NaN where none is near."""
        if self._ref.shape != X.shape:
            self._Q, self._slack2 = self._query(X)
            self._ref = X.copy()
        else:
            shift = X - self._ref
            stale = np.flatnonzero(np.einsum("ij,ij->i", shift, shift) >= self._slack2)
            if stale.size:
                self._Q[stale], self._slack2[stale] = self._query(X[stale])
                self._ref[stale] = X[stale]
        Q = self._Q
        diff = Q - X[:, None, :]
        d2 = diff[..., 0] ** 2 + diff[..., 1] ** 2 + diff[..., 2] ** 2  # (m, k)
        d2[d2 > self._max * self._max] = np.inf
        w = 1.0 / (d2 + self._eps2)  # 0 beyond the bound
        with np.errstate(invalid="ignore", divide="ignore"):  # none near: NaN, unused
            partners = np.einsum("ij,ijk->ik", w, Q) / np.einsum("ij->i", w)[:, None]
        nearest2 = d2[:, 0]
        for j in range(1, self._k):
            nearest2 = np.minimum(nearest2, d2[:, j])
        return np.sqrt(nearest2), partners


def _as_normals(normals_model: ArrayLike, Pm: NDArray[np.float64]) -> NDArray[np.float64]:
    """``normals_model`` as (M, 3) float64, one row per model point of ``Pm`` (ShapeError
    otherwise)."""
    Nm = as_points(normals_model, 3, "normals_model")
    if Nm.shape[0] != Pm.shape[0]:
        raise ShapeError(
            f"normals_model has {Nm.shape[0]} rows but pts_model_mm has {Pm.shape[0]}",
            field="normals_model",
        )
    return Nm


def _check_params(max_distance_mm: float, iterations: int, trim_fraction: float) -> None:
    if not (max_distance_mm > 0) or iterations < 0 or not (0.0 <= trim_fraction < 1.0):
        raise ShapeError(
            "need max_distance_mm > 0, iterations >= 0, 0 <= trim_fraction < 1",
            field="max_distance_mm",
        )


@kernel
def _trimmed_step(
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    X: NDArray[np.float64],
    partners: NDArray[np.float64],
    normals_obj: NDArray[np.float64],
    dist: NDArray[np.float64],
    close: NDArray[np.intp],
    trim_fraction: float,
    centroid: NDArray[np.float64],
    radius: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """One ICP update of the pose ``(R, t)`` from the model points at it ``X`` (m, 3), their
    ``partners`` and distances ``dist`` (m,), over the rows ``close`` (at least 3) less their
    farthest ``trim_fraction``; returns the new pose and a bound on the largest displacement of
    a model point (within ``radius`` of ``centroid``, object frame) that the update caused.

    The step ``(omega, delta)`` (a rotation vector about the model's centroid at the current
    pose, and a translation, mm) is the Gauss-Newton step on the point-to-plane distances
    ``sum ((x + omega x (x - c) + delta - q) . n)^2`` with ``n = R n_obj``, damped by
    ``_DAMPING trace(J^T J)``; both ICP variants take it (compiled, :mod:`._jit`)."""
    keep_n = max(3, int(math.ceil(close.size * (1.0 - trim_fraction))))
    if keep_n < close.size:  # the keep_n nearest
        close = close[np.argsort(dist[close], kind="mergesort")[:keep_n]]
    c = R @ centroid + t  # the model's centroid at the current pose: the rotation's pivot
    M = np.zeros((7, 7))  # [J | r]^T [J | r]
    row = np.empty(7)
    for p in close:
        n0 = R[0, 0] * normals_obj[p, 0] + R[0, 1] * normals_obj[p, 1] + R[0, 2] * normals_obj[p, 2]
        n1 = R[1, 0] * normals_obj[p, 0] + R[1, 1] * normals_obj[p, 1] + R[1, 2] * normals_obj[p, 2]
        n2 = R[2, 0] * normals_obj[p, 0] + R[2, 1] * normals_obj[p, 1] + R[2, 2] * normals_obj[p, 2]
        r0, r1, r2 = X[p, 0] - c[0], X[p, 1] - c[1], X[p, 2] - c[2]
        # d/d omega of (omega x r) . n = r x n; then d/d delta = n; then the residual
        row[0], row[1], row[2] = r1 * n2 - r2 * n1, r2 * n0 - r0 * n2, r0 * n1 - r1 * n0
        row[3], row[4], row[5] = n0, n1, n2
        row[6] = (
            (X[p, 0] - partners[p, 0]) * n0
            + (X[p, 1] - partners[p, 1]) * n1
            + (X[p, 2] - partners[p, 2]) * n2
        )
        for a in range(7):
            for k in range(a, 7):
                M[a, k] += row[a] * row[k]
    trace = 0.0
    for a in range(6):
        trace += M[a, a]
    A = np.empty((6, 6))
    b = np.empty(6)
    step = np.empty(6)
    for a in range(6):
        for k in range(6):
            A[a, k] = M[min(a, k), max(a, k)]
        A[a, a] += _DAMPING * trace + 1e-300
        b[a] = -M[a, 6]
    if not solve6(A, b, step):
        step[:] = 0.0
    dR = rotation_matrix(step[:3])
    # x -> dR (x - c) + c + delta for every model point x at the current pose
    R = dR @ R
    t = dR @ (t - c) + c + step[3:]
    # the pivot's move plus the rotation's |dR - I|_2 * radius about it, |dR - I|_2 =
    # sqrt(3 - tr dR)
    rot_gap = math.sqrt(max(0.0, 3.0 - (dR[0, 0] + dR[1, 1] + dR[2, 2])))
    return R, t, math.sqrt(step[3] ** 2 + step[4] ** 2 + step[5] ** 2) + rot_gap * radius


def warm_up() -> None:
    """Compile (or load from numba's cache) the depth-image ICP on a small exact scene."""
    K = np.array([[500.0, 0.0, 16.0], [0.0, 500.0, 16.0], [0.0, 0.0, 1.0]])
    depth = np.full((32, 32), 500.0)
    g = np.linspace(-10.0, 10.0, 5)
    pts = np.array([(x, y, 0.0) for x in g for y in g])
    normals = np.tile([0.0, 0.0, 1.0], (pts.shape[0], 1))
    refine_icp_depth(pts, normals, depth, K, np.eye(3), np.array([0.5, -0.5, 502.0]))
