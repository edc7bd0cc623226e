"""Point-to-point ICP refinement of a model pose against observed (depth) points.

The model points are in the object frame and the observed points in the camera frame, both in
**millimetres**; the pose maps object to camera: ``x_cam = R @ x_obj + t_mm``.

Only the camera-facing side of an object is visible in depth. Callers should pass the model's
visible-side points (e.g. those whose normals face the camera at the initial pose) when they can;
otherwise the back-side points find no partner within ``max_distance_mm`` (or the worst
``trim_fraction`` of matches is dropped), which keeps them from pulling the fit, at the price of
a lower ``fitness``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from service.errors import DegenerateInput, ShapeError, SolverFailed
from service.geometry._guards import as_matrix, as_points, as_vector
from service.geometry.rigid import kabsch

__all__ = ["IcpResult", "refine_icp"]

_COARSE_POINTS = 500  # model points per coarse iteration (large models only)
_COARSE_SWITCH = 3.0  # switch to all points once an update moves points < this * tolerance


@dataclass(frozen=True)
class IcpResult:
    """The refined camera-from-object pose.

    Attributes:
        R: (3, 3) float64 rotation, object -> camera (``R_cam_from_obj``).
        t_mm: (3,) float64 translation, object -> camera, mm.
        fitness: fraction of model points with an observed point within ``max_distance_mm`` at the
            final pose.
        rmse_mm: RMS distance of those correspondences, mm.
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
) -> IcpResult:
    """Refine ``(R_init, t_init_mm)`` by point-to-point ICP of the model onto the observed points.

    A KD-tree (``scipy.spatial.cKDTree``) is built once on the observed points. Each iteration
    transforms the model by the current pose, matches each model point to its nearest observed
    point, keeps matches within ``max_distance_mm``, drops the worst ``trim_fraction`` of those,
    and updates the pose with a Kabsch fit. It stops when the largest displacement of a model
    point caused by the update is below ``tolerance_mm``.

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
    if not (max_distance_mm > 0) or iterations < 0 or not (0.0 <= trim_fraction < 1.0):
        raise ShapeError(
            "need max_distance_mm > 0, iterations >= 0, 0 <= trim_fraction < 1",
            field="max_distance_mm",
        )
    if Pm.shape[0] < 3 or Po.shape[0] < 3:
        raise DegenerateInput(
            "ICP needs at least 3 model and 3 observed points", field="pts_observed_mm"
        )
    tree = cKDTree(Po)
    # Coarse to fine: iterate on an evenly strided subset of a large model until the updates get
    # small, then on every point; the nearest-neighbour queries are most of the cost.
    stride = max(1, Pm.shape[0] // _COARSE_POINTS) if Pm.shape[0] > 2 * _COARSE_POINTS else 1
    P_cur = Pm[::stride]
    radius = math.sqrt(float(((Pm - Pm.mean(axis=0)) ** 2).sum(axis=1).max()))
    converged = False
    it = 0
    while it < iterations:
        it += 1
        X = P_cur @ R.T + t
        dist, nn = tree.query(X, k=1, distance_upper_bound=max_distance_mm)
        close = np.flatnonzero(np.isfinite(dist))
        if close.size < 3:
            raise SolverFailed(
                f"ICP: only {close.size} model points within {max_distance_mm} mm "
                f"of the observed points",
                field="pts_observed_mm",
            )
        keep_n = max(3, int(math.ceil(close.size * (1.0 - trim_fraction))))
        if keep_n < close.size:
            close = close[np.argpartition(dist[close], keep_n - 1)[:keep_n]]
        try:
            fit = kabsch(X[close], Po[nn[close]])
        except DegenerateInput as exc:
            raise SolverFailed("ICP correspondences are collinear") from exc
        dR, dt = fit.R, fit.t
        R = dR @ R
        t = dR @ t + dt
        # bound on the largest model-point displacement caused by this update: the centroid's
        # move plus the rotation's |dR - I|_2 * radius about it, |dR - I|_2 = sqrt(3 - tr dR)
        c = X.mean(axis=0)
        rot_gap = math.sqrt(max(0.0, 3.0 - float(dR[0, 0] + dR[1, 1] + dR[2, 2])))
        move = float(np.linalg.norm(dR @ c + dt - c)) + rot_gap * radius
        if stride > 1:
            if move < _COARSE_SWITCH * tolerance_mm:
                stride, P_cur = 1, Pm
        elif move < tolerance_mm:
            converged = True
            break
    X = Pm @ R.T + t
    dist, _ = tree.query(X, k=1, distance_upper_bound=max_distance_mm)
    ok = np.isfinite(dist)
    fitness = float(ok.mean())
    rmse = float(np.sqrt(np.mean(dist[ok] ** 2))) if ok.any() else math.inf
    return IcpResult(R, t, fitness, rmse, it, converged)
