"""The numbers a pose response carries besides (R, t), compiled (:mod:`~service.geometry._jit`):
the unit quaternion, the projected points of the object's box, and whether all of them are
finite, in one call per pose.

:func:`~service.geometry.transforms.quat_xyzw_from_matrix` and
:func:`~service.geometry.transforms.project_points_unchecked` are these kernels behind their
checks; the pipeline calls :func:`pose_numbers` once per pose instead of the three numpy
passes (about 40 us of the ~0.3 ms a keypoint pose costs).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from service.geometry._jit import kernel, kernel_array
from service.geometry.pnp_kernels import camera_point

__all__ = ["pose_numbers", "project", "quat_xyzw", "warm_up"]


def quat_xyzw(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit quaternion ``(x, y, z, w)``, ``w >= 0``, of a (3, 3) rotation matrix."""
    return _quat(kernel_array(R))


def project(
    P: NDArray[np.float64], R: NDArray[np.float64], t: NDArray[np.float64], K: NDArray[np.float64]
) -> NDArray[np.float64]:
    """(N, 2) pixels of (N, 3) object points under ``R``, ``t`` and a pinhole ``K``; NaN for a
    point with camera depth ``z <= 0``."""
    return _project(kernel_array(P), kernel_array(R), kernel_array(t), kernel_array(K))


def pose_numbers(
    box: NDArray[np.float64], R: NDArray[np.float64], t: NDArray[np.float64], K: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], bool]:
    """(quaternion (4,), the box points projected (N, 2), whether every number of R, t, the
    quaternion and the projection is finite)."""
    return _numbers(kernel_array(box), kernel_array(R), kernel_array(t), kernel_array(K))


@kernel
def _quat(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit quaternion ``(x, y, z, w)``, ``w >= 0``, of a rotation matrix (Shepperd's method:
    divide by the largest of the four diagonal combinations, the first largest on ties)."""
    m00, m01, m02 = R[0, 0], R[0, 1], R[0, 2]
    m10, m11, m12 = R[1, 0], R[1, 1], R[1, 2]
    m20, m21, m22 = R[2, 0], R[2, 1], R[2, 2]
    tr = m00 + m11 + m22
    i, best = 0, tr
    if m00 > best:
        i, best = 1, m00
    if m11 > best:
        i, best = 2, m11
    if m22 > best:
        i = 3
    q = np.empty(4)
    if i == 0:
        s = 2.0 * math.sqrt(max(1.0 + tr, 0.0))
        q[0], q[1], q[2], q[3] = m21 - m12, m02 - m20, m10 - m01, 0.25 * s * s
    elif i == 1:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 0.0))
        q[0], q[1], q[2], q[3] = 0.25 * s * s, m01 + m10, m02 + m20, m21 - m12
    elif i == 2:
        s = 2.0 * math.sqrt(max(1.0 + m11 - m00 - m22, 0.0))
        q[0], q[1], q[2], q[3] = m01 + m10, 0.25 * s * s, m12 + m21, m02 - m20
    else:
        s = 2.0 * math.sqrt(max(1.0 + m22 - m00 - m11, 0.0))
        q[0], q[1], q[2], q[3] = m02 + m20, m12 + m21, 0.25 * s * s, m10 - m01
    if not s > 0:  # not a rotation (NaN): numpy's division would give NaN too
        q[:] = np.nan
        return q
    for j in range(4):
        q[j] /= s
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not n > 0:
        q[:] = np.nan
        return q
    sign = -1.0 if q[3] < 0 else 1.0
    for j in range(4):
        q[j] = sign * (q[j] / n)
    return q


@kernel
def _project(
    P: NDArray[np.float64], R: NDArray[np.float64], t: NDArray[np.float64], K: NDArray[np.float64]
) -> NDArray[np.float64]:
    n = P.shape[0]
    uv = np.empty((n, 2))
    for i in range(n):
        X, Y, Z = camera_point(P, i, R, t)
        if Z > 0:
            uv[i, 0] = (K[0, 0] * X + K[0, 1] * Y + K[0, 2] * Z) / Z
            uv[i, 1] = (K[1, 0] * X + K[1, 1] * Y + K[1, 2] * Z) / Z
        else:  # on or behind the camera plane, or NaN
            uv[i, 0] = np.nan
            uv[i, 1] = np.nan
    return uv


@kernel
def _numbers(
    box: NDArray[np.float64], R: NDArray[np.float64], t: NDArray[np.float64], K: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], bool]:
    q = _quat(R)
    uv = _project(box, R, t, K)
    finite = bool(np.isfinite(R).all() and np.isfinite(t).all())
    finite = finite and bool(np.isfinite(q).all() and np.isfinite(uv).all())
    return q, uv, finite


def warm_up() -> None:
    """Compile (or load) the kernels for the float64 arrays the pipeline passes."""
    R = np.eye(3)
    t = np.array([0.0, 0.0, 500.0])
    K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    pose_numbers(np.zeros((9, 3)), R, t, K)
    quat_xyzw(R)
    project(np.zeros((9, 3)), R, t, K)
