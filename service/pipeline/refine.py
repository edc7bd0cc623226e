"""Optional depth refinement of a solved pose: ICP of the object's point sample onto the depth
in its detection box (projective association on the depth image itself, no point cloud)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from service.errors import DegenerateInput
from service.geometry.backproject import box_pixel_window
from service.geometry.icp import refine_icp_depth
from service.geometry.normals import estimate_normals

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
    """Which points of the sample the camera sees at this pose: a (P,) bool mask.

    Depth shows only the front surface; matching hidden points too would pull the model off.
    A z-buffer keeps each point within ``tolerance_mm`` of the nearest point in its grid cell;
    cells are sized to hold about ``points_per_cell`` points, since a sparse sample leaves hidden
    points alone in small cells. ``pts_obj_mm`` (P, 3), ``K`` (3, 3). Every point when fewer
    than 3 would be kept.
    """
    pts_cam = pts_obj_mm @ R_cam_from_obj.T + t_cam_from_obj_mm
    z = pts_cam[:, 2]
    front = z > 1e-6
    every = np.ones(len(pts_obj_mm), dtype=bool)
    if front.sum() < 3:
        return every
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
    return seen if seen.sum() >= 3 else every


def box_depth_view(
    depth_mm: np.ndarray, K: np.ndarray, box_xyxy: tuple[float, ...], pad_px: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """The depth inside a detection box (grown by ``pad_px``, clipped to the image) as a view,
    and the intrinsics of that window (the principal point moved by its corner)."""
    b = box_xyxy
    grown = (b[0] - pad_px, b[1] - pad_px, b[2] + pad_px, b[3] + pad_px)
    x0, y0, x1, y1 = box_pixel_window(depth_mm.shape, grown)
    Kw = np.array(K, dtype=np.float64, copy=True)
    Kw[0, 2] -= x0
    Kw[1, 2] -= y0
    return depth_mm[y0:y1, x0:x1], Kw


def refine_with_depth(
    pts_obj_mm: np.ndarray,
    depth_mm: np.ndarray,
    box_xyxy: tuple[float, ...],
    R_cam_from_obj: np.ndarray,
    t_cam_from_obj_mm: np.ndarray,
    K: np.ndarray,
    *,
    max_distance_mm: float,
    iterations: int,
    normals_obj: np.ndarray | None = None,
) -> Refined:
    """ICP of the sample's visible points onto the depth (mm, (H, W)) inside the detection box;
    ``normals_obj`` (P, 3) are the sample's normals (estimated per call from the visible points
    when not given)."""
    window, Kw = box_depth_view(depth_mm, K, box_xyxy)
    observed = int(np.count_nonzero(window > 0))  # NaN compares False
    if observed < MIN_OBSERVED_POINTS:
        raise DegenerateInput(
            f"ICP needs at least {MIN_OBSERVED_POINTS} depth points in the box, got {observed}",
            field="depth",
        )
    seen = visible_points(pts_obj_mm, R_cam_from_obj, t_cam_from_obj_mm, K)
    pts = pts_obj_mm[seen]
    normals = estimate_normals(pts) if normals_obj is None else normals_obj[seen]
    res = refine_icp_depth(
        pts,
        normals,
        window,
        Kw,
        R_cam_from_obj,
        t_cam_from_obj_mm,
        max_distance_mm=max_distance_mm,
        iterations=iterations,
    )
    return Refined(res.R, res.t_mm, float(res.rmse_mm), float(res.fitness))
