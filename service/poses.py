"""One estimated pose and how it was solved: the pipeline's results and the client's parsed
responses are the same records."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SolverInfo:
    """The solver's report: method (``+icp`` when refined), inlier count, and its fit error:
    ``reprojection_error_px`` (pixels) for the 2D solvers, ``fit_rmse_mm`` (millimetres) for the
    3D fits and ICP; None where the solver does not measure it."""

    method: str
    inliers: int
    reprojection_error_px: float | None
    fit_rmse_mm: float | None
    refined: bool


@dataclass(frozen=True)
class Pose:
    """One object's pose: ``x_cam = R_cam_from_obj @ x_obj + t_cam_from_obj_m`` (metres).

    R_cam_from_obj: (3, 3) float64; t_cam_from_obj_m: (3,) float64 metres, camera frame (OpenCV:
    x right, y down, z forward); quaternion_xyzw: (4,); cuboid_px: (9, 2) pixels, the 8
    projected box corners then the centre; bbox_xyxy: detector box in pixels. The client's
    parsed responses hold read-only arrays.
    """

    object_id: int
    object_name: str
    confidence: float
    detection_score: float
    bbox_xyxy: tuple[float, float, float, float]
    R_cam_from_obj: np.ndarray
    t_cam_from_obj_m: np.ndarray
    quaternion_xyzw: np.ndarray
    cuboid_px: np.ndarray
    size_m: tuple[float, float, float] | None
    solver: SolverInfo

    @property
    def T_cam_from_obj(self) -> np.ndarray:
        """(4, 4) float64 homogeneous transform, translation in metres."""
        T = np.eye(4)
        T[:3, :3] = self.R_cam_from_obj
        T[:3, 3] = self.t_cam_from_obj_m
        return T
