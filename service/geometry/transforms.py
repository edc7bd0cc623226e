"""Rigid transforms, rotations, projection and the BOP box keypoints.

Conventions (docs/model-contracts.md): a pose maps object to camera coordinates,
``x_cam = R_cam_from_obj @ x_obj + t_cam_from_obj``; the camera is OpenCV's (x right, y down,
z forward); object-frame lengths are millimetres. Quaternions are ``(x, y, z, w)`` (scipy's order),
canonicalised to ``w >= 0``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.errors import DegenerateInput, ShapeError
from service.geometry import pose_record
from service.geometry._guards import as_intrinsics, as_matrix, as_points, as_vector

__all__ = [
    "project_points",
    "project_points_unchecked",
    "quat_xyzw_from_matrix",
    "matrix_from_quat_xyzw",
    "cuboid_corners_mm",
    "box_keypoints_mm",
    "compose_poses",
    "invert_pose",
    "rotation_angle_deg",
    "as_rotation",
]

_ORTHO_TOL = 1e-3
_BOX_KEYS = ("min_x", "min_y", "min_z", "size_x", "size_y", "size_z")


def as_rotation(R: ArrayLike, name: str = "R") -> NDArray[np.float64]:
    """``R`` as a float64 (3, 3) rotation; raises DegenerateInput unless ``R^T R = I`` (within 1e-3)
    and ``det R > 0``."""
    arr = as_matrix(R, (3, 3), name)
    err, det = _orthonormality(arr.tolist())
    if err > _ORTHO_TOL or det <= 0:
        raise DegenerateInput(
            f"{name} is not a rotation matrix (|R^T R - I| = {err:.2e})", field=name
        )
    return arr


def _orthonormality(m: list[list[float]]) -> tuple[float, float]:
    """``max |R^T R - I|`` and ``det R`` of a 3 x 3 matrix given as nested lists, in plain
    float arithmetic (numpy's per-call overhead is most of the cost at this size)."""
    err = 0.0
    for i in range(3):
        for j in range(i, 3):
            g = m[0][i] * m[0][j] + m[1][i] * m[1][j] + m[2][i] * m[2][j]
            err = max(err, abs(g - (1.0 if i == j else 0.0)))
    (a, b, c), (d, e, f), (g, h, k) = m
    return err, a * (e * k - f * h) - b * (d * k - f * g) + c * (d * h - e * g)


def project_points(
    pts_obj_mm: ArrayLike,
    R_cam_from_obj: ArrayLike,
    t_cam_from_obj_mm: ArrayLike,
    K: ArrayLike,
) -> NDArray[np.float64]:
    """Project object-frame points into the image with a pinhole camera (no distortion).

    Args:
        pts_obj_mm: (N, 3) points in the object frame, mm.
        R_cam_from_obj: (3, 3) rotation, object -> camera.
        t_cam_from_obj_mm: (3,) translation, object -> camera, mm.
        K: (3, 3) intrinsics, pixels.

    Returns:
        (N, 2) float64 pixel coordinates ``(u, v)`` (u = column). Points with camera depth
        ``z <= 0`` (on or behind the camera plane) have no image and come back as NaN.
    """
    return project_points_unchecked(
        as_points(pts_obj_mm, 3, "pts_obj_mm"),
        as_matrix(R_cam_from_obj, (3, 3), "R_cam_from_obj"),
        as_vector(t_cam_from_obj_mm, 3, "t_cam_from_obj_mm"),
        as_intrinsics(K),
    )


def project_points_unchecked(
    P: NDArray[np.float64], R: NDArray[np.float64], t: NDArray[np.float64], Km: NDArray[np.float64]
) -> NDArray[np.float64]:
    """:func:`project_points` for inputs already checked: float64 arrays of shapes (N, 3), (3, 3),
    (3,) and a pinhole (3, 3) (e.g. a solver's pose and a validated camera); the same result,
    without the ~10 us of checks."""
    return pose_record.project(P, R, t, Km)


def quat_xyzw_from_matrix(R: ArrayLike) -> NDArray[np.float64]:
    """Unit quaternion ``(x, y, z, w)`` of a rotation matrix, with ``w >= 0``.

    Args:
        R: (3, 3) rotation matrix (any frames; the quaternion rotates the same way).

    Returns:
        (4,) float64 unit quaternion, canonical sign ``w >= 0``.
    """
    # Shepperd's method, compiled (service.geometry.pose_record)
    return pose_record.quat_xyzw(as_rotation(R))


def matrix_from_quat_xyzw(q: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrix of a quaternion ``(x, y, z, w)``; the quaternion is normalised first.

    Args:
        q: (4,) quaternion, any non-zero norm.

    Returns:
        (3, 3) float64 rotation matrix.

    Raises:
        DegenerateInput: the quaternion's norm is (near) zero.
    """
    v = as_vector(q, 4, "q")
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        raise DegenerateInput("quaternion has zero norm", field="q")
    x, y, z, w = v / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _box_bounds(box: Mapping[str, float]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    missing = [k for k in _BOX_KEYS if k not in box]
    if missing:
        raise ShapeError(f"box is missing {', '.join(missing)}", field="box")
    lo = np.array([box["min_x"], box["min_y"], box["min_z"]], dtype=np.float64)
    size = np.array([box["size_x"], box["size_y"], box["size_z"]], dtype=np.float64)
    if not np.all(np.isfinite(lo)) or not np.all(np.isfinite(size)) or np.any(size <= 0):
        raise DegenerateInput("box bounds must be finite with positive sizes", field="box")
    return lo, lo + size


def cuboid_corners_mm(box: Mapping[str, float]) -> NDArray[np.float64]:
    """The 8 corners of a BOP ``models_info`` box, object frame, mm.

    Args:
        box: mapping with ``min_x, min_y, min_z, size_x, size_y, size_z`` (mm).

    Returns:
        (8, 3) float64; corner ``i`` takes max x if bit 2 of ``i`` is set, max y if bit 1, max z if
        bit 0 (x slowest): ``(-,-,-), (-,-,+), (-,+,-), (-,+,+), (+,-,-), ...``.
    """
    lo, hi = _box_bounds(box)
    bits = (np.arange(8)[:, None] >> np.array([2, 1, 0])) & 1
    return np.where(bits == 1, hi, lo)


def box_keypoints_mm(box: Mapping[str, float]) -> NDArray[np.float64]:
    """The 9 box keypoints of the bundled models: the 8 corners (:func:`cuboid_corners_mm` order),
    then the box centre. (9, 3) float64, object frame, mm."""
    lo, hi = _box_bounds(box)
    return np.vstack([cuboid_corners_mm(box), (lo + hi) / 2])


def compose_poses(
    R_ab: ArrayLike, t_ab: ArrayLike, R_bc: ArrayLike, t_bc: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Compose ``a_from_b`` with ``b_from_c`` into ``a_from_c``.

    ``x_a = R_ab x_b + t_ab`` and ``x_b = R_bc x_c + t_bc`` give ``R_ac = R_ab R_bc`` and
    ``t_ac = R_ab t_bc + t_ab``. Translations share one unit (whatever the caller uses).

    Returns:
        ``(R_ac (3, 3), t_ac (3,))`` float64.
    """
    Ra = as_matrix(R_ab, (3, 3), "R_ab")
    ta = as_vector(t_ab, 3, "t_ab")
    Rb = as_matrix(R_bc, (3, 3), "R_bc")
    tb = as_vector(t_bc, 3, "t_bc")
    return Ra @ Rb, Ra @ tb + ta


def invert_pose(R: ArrayLike, t: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Invert ``b_from_a`` = ``(R, t)`` into ``a_from_b`` = ``(R^T, -R^T t)`` (same length unit)."""
    Rm = as_matrix(R, (3, 3), "R")
    tv = as_vector(t, 3, "t")
    return Rm.T.copy(), -(Rm.T @ tv)


def rotation_angle_deg(R_a: ArrayLike, R_b: ArrayLike) -> float:
    """Geodesic angle between two rotations, degrees in [0, 180]: the angle of ``R_a^T R_b``."""
    Ra = as_matrix(R_a, (3, 3), "R_a")
    Rb = as_matrix(R_b, (3, 3), "R_b")
    M = Ra.T @ Rb
    # atan2 of (sin, cos) keeps precision near 0 and 180 degrees, where acos alone loses it.
    c = (M[0, 0] + M[1, 1] + M[2, 2] - 1.0) / 2.0
    s = 0.5 * math.sqrt(
        (M[2, 1] - M[1, 2]) ** 2 + (M[0, 2] - M[2, 0]) ** 2 + (M[1, 0] - M[0, 1]) ** 2
    )
    return math.degrees(math.atan2(s, c))
