"""The reprojection problem of a PnP solve, its errors at a pose, and the Levenberg-Marquardt
refinement that minimises them (on the compiled kernels of :mod:`~service.geometry.pnp_kernels`).

The PnP solvers (:mod:`~service.geometry.pnp`) keep a pose as ``(R, t)``: the (3, 3) rotation
and the (3,) translation (mm) of ``x_cam = R @ x_obj + t``.

OpenCV's solvers (SQPnP) ignore the skew ``K[0, 1]``. A skewed camera is handled exactly:
``u = fx x' + s y' + cx`` is ``u' + (s / fy) (v - cy)`` with ``u'`` the projection through the
unskewed matrix, so OpenCV is given the observations moved to ``u' = u - (s / fy) (v - cy)`` and
the unskewed matrix (:attr:`Reprojection.uv_cv`, :attr:`Reprojection.K_cv`); the errors and the
refinement use the true ``K`` and pixels.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from service.geometry import pnp_kernels

__all__ = ["Reprojection", "refine_lm"]


class Reprojection:
    """The reprojection problem of ``n`` correspondences through a pinhole camera.

    Args:
        P: (n, 3) float64 object points, mm.
        uv: (n, 2) float64 image points ``(u, v)``, pixels.
        K: (3, 3) float64 pinhole intrinsics, pixels (skew allowed, ``K[2, 2] == 1``).

    Attributes:
        P, uv, K: the inputs, C-contiguous float64.
        uv_cv: (n, 2) the image points OpenCV's solvers are given (unskewed, see the module).
        K_cv: (3, 3) ``K`` without its skew.
        n: number of correspondences.
    """

    __slots__ = ("P", "uv", "K", "uv_cv", "K_cv", "n")

    def __init__(self, P: NDArray[np.float64], uv: NDArray[np.float64], K: NDArray[np.float64]):
        self.P = np.ascontiguousarray(P, dtype=np.float64)
        self.uv = np.ascontiguousarray(uv, dtype=np.float64)
        self.K = np.ascontiguousarray(K, dtype=np.float64)
        self.n = self.P.shape[0]
        skew = float(K[0, 1])
        if skew == 0.0:
            self.uv_cv, self.K_cv = self.uv, self.K
        else:
            self.uv_cv = self.uv.copy()
            self.uv_cv[:, 0] -= (skew / float(K[1, 1])) * (self.uv[:, 1] - K[1, 2])
            self.K_cv = self.K.copy()
            self.K_cv[0, 1] = 0.0

    def sq_errors(self, R: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.float64]:
        """(n,) squared reprojection errors, px^2, at the pose ``(R, t)`` ((3, 3), (3,) mm);
        ``inf`` for points at or behind the camera."""
        return pnp_kernels.sq_errors(self.P, self.uv, self.K, R, t)


def refine_lm(
    prob: Reprojection,
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    *,
    weights: NDArray[np.float64] | None = None,
    whiten: NDArray[np.float64] | None = None,
    max_iterations: int = 20,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Levenberg-Marquardt on the pose ``(R, t)`` minimising ``sum_i |W_i (proj_i - uv_i)|^2``.

    Args:
        prob: the correspondences and camera.
        R: (3, 3) float64 start rotation, object -> camera.
        t: (3,) float64 start translation, mm.
        weights: optional (n,) weights >= 0: ``W_i = sqrt(weights[i]) I`` (weighted least
            squares; 0 leaves a point out).
        whiten: optional (n, 2, 2) ``W_i`` (e.g. the transposed Cholesky factor of an inverse
            covariance: the Mahalanobis error). Neither: unweighted.
        max_iterations: most LM steps.

    Returns:
        ``(R, t, e2)``: the refined pose and the (n,) squared reprojection errors at it, px^2
        (``inf`` at or behind the camera).
    """
    if whiten is not None:
        return pnp_kernels.refine_lm(
            prob.P, prob.uv, prob.K, R, t, np.ascontiguousarray(whiten, dtype=np.float64),
            max_iterations,
        )  # fmt: skip
    w = np.ones(prob.n) if weights is None else weights
    return pnp_kernels.refine_lm_weighted(prob.P, prob.uv, prob.K, R, t, w, max_iterations)
