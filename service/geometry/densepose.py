"""Pose selection and averaging over per-point pose hypotheses (the ``densepose`` models).

Each hypothesis ``i`` is a camera-from-object pose: rotation quaternion ``quats_xyzw[i]``
``(x, y, z, w)`` and translation ``t_cam_m[i]`` in **metres**, camera frame; ``confidence[i]`` is
the network's confidence (any non-negative scale).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.errors import DegenerateInput, ShapeError
from service.geometry._guards import require_finite_pose
from service.geometry.transforms import matrix_from_quat_xyzw

__all__ = ["DensePoseResult", "select_best_pose", "average_poses"]


@dataclass(frozen=True)
class DensePoseResult:
    """One camera-from-object pose chosen from or averaged over the hypotheses.

    Attributes:
        R: (3, 3) float64 rotation, object -> camera (``R_cam_from_obj``).
        t: (3,) float64 translation, object -> camera, **metres** (``t_cam_from_obj_m``).
        confidence: the chosen hypothesis' confidence (best), or the mean confidence of the
            hypotheses averaged.
        index: index of the most confident hypothesis (for an average too).
    """

    R: NDArray[np.float64]
    t: NDArray[np.float64]
    confidence: float
    index: int

    @property
    def R_cam_from_obj(self) -> NDArray[np.float64]:
        return self.R

    @property
    def t_cam_from_obj_m(self) -> NDArray[np.float64]:
        return self.t


def _check(
    quats_xyzw: ArrayLike, t_cam_m: ArrayLike, confidence: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.intp]]:
    """Arrays as float64 plus the indices of usable hypotheses (finite, non-zero quaternion,
    confidence > 0 or, when all are 0, every finite one)."""
    q = np.asarray(quats_xyzw, dtype=np.float64)
    t = np.asarray(t_cam_m, dtype=np.float64)
    c = np.asarray(confidence, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 4:
        raise ShapeError(f"quats_xyzw must be (N, 4), got {q.shape}", field="quats_xyzw")
    n = q.shape[0]
    if t.shape != (n, 3):
        raise ShapeError(f"t_cam_m must be ({n}, 3), got {t.shape}", field="t_cam_m")
    if c.shape != (n,):
        raise ShapeError(f"confidence must be ({n},), got {c.shape}", field="confidence")
    norm = np.linalg.norm(q, axis=1)
    usable = (
        np.isfinite(q).all(axis=1)
        & np.isfinite(t).all(axis=1)
        & np.isfinite(c)
        & (norm > 1e-8)
        & (c >= 0)
    )
    idx = np.flatnonzero(usable)
    if idx.size == 0:
        raise DegenerateInput(
            "no usable pose hypothesis (all non-finite, zero or negative confidence)",
            field="quats_xyzw",
        )
    with np.errstate(invalid="ignore", divide="ignore"):
        q = q / norm[:, None]
    return q, t, c, idx


def select_best_pose(
    quats_xyzw: ArrayLike, t_cam_m: ArrayLike, confidence: ArrayLike
) -> DensePoseResult:
    """The most confident hypothesis (lowest index on ties).

    Args:
        quats_xyzw: (N, 4) rotation quaternions ``(x, y, z, w)``, camera-from-object.
        t_cam_m: (N, 3) translations, camera frame, metres.
        confidence: (N,) confidences >= 0.

    Returns:
        :class:`DensePoseResult` (``t`` in metres).

    Raises:
        ShapeError: wrong shapes. DegenerateInput: no usable hypothesis.
    """
    q, t, c, idx = _check(quats_xyzw, t_cam_m, confidence)
    best = int(idx[np.argmax(c[idx])])
    return DensePoseResult(matrix_from_quat_xyzw(q[best]), t[best].copy(), float(c[best]), best)


def average_poses(
    quats_xyzw: ArrayLike,
    t_cam_m: ArrayLike,
    confidence: ArrayLike,
    *,
    top_k: int | None = None,
) -> DensePoseResult:
    """Confidence-weighted average pose over the (``top_k`` most confident) hypotheses.

    The rotation is the weighted quaternion mean of Markley et al. (2007): the eigenvector of the
    largest eigenvalue of ``M = sum_i c_i q_i q_i^T``, which is sign-invariant (``q`` and ``-q``
    are the same rotation). The translation is the weighted mean. When every confidence is 0 the
    weights are uniform.

    Args:
        quats_xyzw: (N, 4) rotation quaternions ``(x, y, z, w)``, camera-from-object.
        t_cam_m: (N, 3) translations, camera frame, metres.
        confidence: (N,) confidences >= 0.
        top_k: average only the ``top_k`` most confident usable hypotheses (all when None).

    Returns:
        :class:`DensePoseResult` with the mean confidence of those averaged and the index of the
        most confident one.

    Raises:
        ShapeError: wrong shapes or ``top_k < 1``. DegenerateInput: no usable hypothesis.
    """
    q, t, c, idx = _check(quats_xyzw, t_cam_m, confidence)
    if top_k is not None:
        if top_k < 1:
            raise ShapeError(f"top_k must be >= 1, got {top_k}", field="top_k")
        order = idx[np.argsort(-c[idx], kind="stable")]
        idx = order[: int(top_k)]
    w = c[idx]
    if not w.sum() > 0:
        w = np.ones_like(w)
    qs, ts = q[idx], t[idx]
    M = (qs * w[:, None]).T @ qs
    _, _, vecs = cv2.eigen(M)  # eigenvalues in descending order, eigenvectors as rows
    q_mean = vecs[0]
    t_mean = (w @ ts) / w.sum()
    best = int(idx[np.argmax(c[idx])])
    R = matrix_from_quat_xyzw(q_mean)
    require_finite_pose(R, t_mean, "the pose average")
    return DensePoseResult(R, t_mean, float(c[idx].mean()), best)
