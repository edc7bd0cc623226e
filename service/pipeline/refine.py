"""Optional depth refinement of a solved pose: ICP of the object's point sample onto the depth
in its detection box (projective association on the depth image itself, no point cloud)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from service.errors import DegenerateInput
from service.geometry.backproject import box_pixel_window
from service.geometry.icp import refine_icp_depth
from service.geometry.normals import estimate_normals
from service.geometry.visibility import visible_points

MIN_OBSERVED_POINTS = 30


@dataclass(frozen=True)
class Refined:
    R_cam_from_obj: np.ndarray
    t_cam_from_obj_mm: np.ndarray
    fit_rmse_mm: float
    fitness: float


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
