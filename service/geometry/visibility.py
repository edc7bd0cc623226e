"""Which points of an object's sample the camera sees at a pose: a coarse z-buffer, compiled
(:mod:`~service.geometry._jit`). Depth refinement matches only these to the depth image (depth
shows the front surface; matching hidden points too would pull the model off)."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from service.geometry._jit import kernel, kernel_array
from service.geometry.pnp_kernels import camera_point

__all__ = ["visible_points", "warm_up"]


def visible_points(
    pts_obj_mm: NDArray[np.float64],
    R_cam_from_obj: NDArray[np.float64],
    t_cam_from_obj_mm: NDArray[np.float64],
    K: NDArray[np.float64],
    *,
    points_per_cell: float = 12.0,
    tolerance_mm: float = 3.0,
) -> NDArray[np.bool_]:
    """A (P,) bool mask of the points of ``pts_obj_mm`` (P, 3) that the camera ``K`` (3, 3)
    sees at the pose: a z-buffer over a grid of image cells keeps each point in front of the
    camera within ``tolerance_mm`` of the nearest point of its cell; cells are sized to hold
    about ``points_per_cell`` points, since a sparse sample leaves hidden points alone in small
    cells. Every point when fewer than 3 would be kept, and when the projection is not finite or
    spreads over an absurd grid (a pose that puts points just in front of the lens)."""
    return _visible(
        kernel_array(pts_obj_mm),
        kernel_array(R_cam_from_obj),
        kernel_array(t_cam_from_obj_mm),
        float(K[0, 0]),
        float(K[1, 1]),
        float(K[0, 2]),
        float(K[1, 2]),
        float(points_per_cell),
        float(tolerance_mm),
    )


@kernel
def _visible(
    P: NDArray[np.float64],
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    points_per_cell: float,
    tolerance_mm: float,
) -> NDArray[np.bool_]:
    n = P.shape[0]
    z = np.empty(n)
    u = np.empty(n)
    v = np.empty(n)
    front = np.zeros(n, dtype=np.bool_)
    n_front = 0
    u_min = v_min = np.inf
    u_max = v_max = -np.inf
    for i in range(n):
        X, Y, Z = camera_point(P, i, R, t)
        z[i] = Z
        if Z > 1e-6:
            front[i] = True
            n_front += 1
            u[i] = X / Z * fx + cx
            v[i] = Y / Z * fy + cy
            if not (math.isfinite(u[i]) and math.isfinite(v[i])):
                return np.ones(n, dtype=np.bool_)  # a non-finite pose: nothing to judge by
            u_min, u_max = min(u_min, u[i]), max(u_max, u[i])
            v_min, v_max = min(v_min, v[i]), max(v_max, v[i])
    every = np.ones(n, dtype=np.bool_)
    if n_front < 3:
        return every
    area = max((u_max - u_min) * (v_max - v_min), 1.0)
    cell = max(1.0, math.sqrt(area * points_per_cell / n_front))
    c0, r0 = math.floor(u_min / cell), math.floor(v_min / cell)
    rows_f, cols_f = math.floor(v_max / cell) - r0 + 1, math.floor(u_max / cell) - c0 + 1
    if rows_f * cols_f > 64 * n + 1_000_000:  # points flung across ~1e12 px: no grid for that
        return every
    rows, cols = int(rows_f), int(cols_f)
    key = np.empty(n, dtype=np.int64)
    nearest = np.full(cols * rows, np.inf)
    for i in range(n):
        if front[i]:
            k = int(math.floor(u[i] / cell) - c0) * rows + int(math.floor(v[i] / cell) - r0)
            key[i] = k
            if z[i] < nearest[k]:
                nearest[k] = z[i]
    seen = np.zeros(n, dtype=np.bool_)
    count = 0
    for i in range(n):
        if front[i] and z[i] <= nearest[key[i]] + tolerance_mm:
            seen[i] = True
            count += 1
    return seen if count >= 3 else every


def warm_up() -> None:
    """Compile (or load from numba's cache) the z-buffer for the arrays the refinement passes."""
    pts = np.random.default_rng(0).normal(size=(16, 3)) * 30.0
    K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    visible_points(pts, np.eye(3), np.array([0.0, 0.0, 600.0]), K)
