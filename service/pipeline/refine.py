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


def camera_facing_points(
    pts_obj_mm: np.ndarray, R_cam_from_obj: np.ndarray, t_cam_from_obj_mm: np.ndarray
) -> np.ndarray:
    """The half of the point sample nearer the camera than the object centre, in the object frame.

    Depth only sees the front of the object; matching the back side too would pull the model
    towards the camera. Splitting at the centre along the viewing ray is a cheap stand-in for a
    visibility test, good for the compact objects this serves.
    """
    centre_obj = pts_obj_mm.mean(axis=0)
    centre_cam = R_cam_from_obj @ centre_obj + t_cam_from_obj_mm
    ray = centre_cam / max(np.linalg.norm(centre_cam), 1e-9)
    pts_cam = pts_obj_mm @ R_cam_from_obj.T + t_cam_from_obj_mm
    front = (pts_cam - centre_cam) @ ray <= 0.0
    return pts_obj_mm[front] if front.sum() >= 3 else pts_obj_mm


def refine_with_depth(
    pts_obj_mm: np.ndarray,
    pts_observed_mm: np.ndarray,
    R_cam_from_obj: np.ndarray,
    t_cam_from_obj_mm: np.ndarray,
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
    model = camera_facing_points(pts_obj_mm, R_cam_from_obj, t_cam_from_obj_mm)
    res = refine_icp(
        model,
        pts_observed_mm,
        R_cam_from_obj,
        t_cam_from_obj_mm,
        max_distance_mm=max_distance_mm,
        iterations=iterations,
    )
    return Refined(res.R, res.t_mm, float(res.rmse_mm), float(res.fitness))
