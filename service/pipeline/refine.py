"""Optional depth refinement of a solved pose: ICP of the object's point sample onto the depth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from service.errors import DegenerateInput
from service.geometry.icp import refine_icp

MIN_OBSERVED_POINTS = 30


@dataclass(frozen=True)
class Refined:
    R_cam_from_obj: np.ndarray
    t_cam_from_obj_mm: np.ndarray
    fit_rmse_mm: float
    fitness: float


def visible_points(
    pts_obj_mm: np.ndarray,
    R_cam_from_obj: np.ndarray,
    t_cam_from_obj_mm: np.ndarray,
    K: np.ndarray,
    *,
    points_per_cell: float = 12.0,
    tolerance_mm: float = 3.0,
) -> np.ndarray:
    """The points of the sample the camera sees at this pose, in the object frame.

    Depth shows only the front surface; matching hidden points too would pull the model off.
    A z-buffer keeps each point within ``tolerance_mm`` of the nearest point in its grid cell;
    cells are sized to hold about ``points_per_cell`` points, since a sparse sample leaves hidden
    points alone in small cells. ``pts_obj_mm`` (P, 3), ``K`` (3, 3); returns (V, 3).
    """
    pts_cam = pts_obj_mm @ R_cam_from_obj.T + t_cam_from_obj_mm
    z = pts_cam[:, 2]
    front = z > 1e-6
    if front.sum() < 3:
        return pts_obj_mm
    uv = pts_cam[front, :2] / z[front, None] * (K[0, 0], K[1, 1]) + (K[0, 2], K[1, 2])
    extent = uv.max(axis=0) - uv.min(axis=0)
    cell_px = max(1.0, float(np.sqrt(max(extent[0] * extent[1], 1.0) * points_per_cell / len(uv))))
    cells = np.floor(uv / cell_px).astype(np.int64)
    cells -= cells.min(axis=0)
    key = cells[:, 0] * (int(cells[:, 1].max()) + 1) + cells[:, 1]
    nearest = np.full(int(key.max()) + 1, np.inf)
    np.minimum.at(nearest, key, z[front])
    seen = np.zeros(len(pts_obj_mm), dtype=bool)
    seen[np.flatnonzero(front)] = z[front] <= nearest[key] + tolerance_mm
    return pts_obj_mm[seen] if seen.sum() >= 3 else pts_obj_mm


def refine_with_depth(
    pts_obj_mm: np.ndarray,
    pts_observed_mm: np.ndarray,
    R_cam_from_obj: np.ndarray,
    t_cam_from_obj_mm: np.ndarray,
    K: np.ndarray,
    *,
    max_distance_mm: float,
    iterations: int,
) -> Refined:
    if len(pts_observed_mm) < MIN_OBSERVED_POINTS:
        raise DegenerateInput(
            f"ICP needs at least {MIN_OBSERVED_POINTS} depth points in the box, "
            f"got {len(pts_observed_mm)}",
            field="depth",
        )
    model = visible_points(pts_obj_mm, R_cam_from_obj, t_cam_from_obj_mm, K)
    res = refine_icp(
        model,
        pts_observed_mm,
        R_cam_from_obj,
        t_cam_from_obj_mm,
        max_distance_mm=max_distance_mm,
        iterations=iterations,
    )
    return Refined(res.R, res.t_mm, float(res.rmse_mm), float(res.fitness))
