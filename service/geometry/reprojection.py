"""Reprojection residuals of a pose, the Levenberg-Marquardt refinement that minimises them, and
the errors of a stack of poses at once (RANSAC's scoring).

The PnP solvers (:mod:`~service.geometry.pnp`) keep a pose as one ``(6, 1)`` float64 column
``x = (rvec, t_cam_from_obj_mm)``: a Rodrigues vector and a translation in mm, OpenCV's order.
One evaluation at a pose fills a ``(2n, 15)`` buffer whose first 7 columns are ``[J | r]``: rows
``2i`` and ``2i + 1`` are the ``u`` and ``v`` rows of point ``i``, ``r`` the residual
``projection - observation`` in pixels and ``J`` its Jacobian with respect to ``x``, both from
one ``cv2.projectPoints`` call that writes its Jacobian into the buffer in place (its columns 6
to 14, derivatives by the intrinsics, are not needed: ``r`` overwrites column 6). The normal
equations come from one matrix product ``[J | r]^T W [J | r]`` (``J^T W J``, ``J^T W r`` and the
cost at once), which keeps a refinement of 9 keypoints to a few dozen numpy calls; the per-call
overhead of numpy, not arithmetic, is what such a small problem costs.

``cv2.projectPoints`` ignores the skew ``K[0, 1]``. A skewed camera is handled exactly:
``u = fx x' + s y' + cx`` is ``u' + (s / fy) (v - cy)`` with ``u'`` the projection through the
unskewed matrix, so the observations are moved to ``u' = u - (s / fy) (v - cy)`` (what OpenCV's
solvers are given as well) and every residual and Jacobian row pair is sheared back by
``[[1, s / fy], [0, 1]]``: the residuals stay the true pixel errors.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

__all__ = ["Reprojection", "refine_lm", "rotations", "sq_errors_batch"]

# LM takes a step below this (rad; and times the depth, mm) without evaluating it, and stops:
# 1e-4 rad = 0.006 deg, 0.06 mm at 600 mm, well under what 1 px of keypoint noise leaves.
_STEP_TOL = 1e-4
_EYE6 = np.eye(6)
_TINY_EYE6 = 1e-12 * _EYE6  # keeps a rank-deficient system solvable
_LAMBDA0 = 1e-3  # LM's first damping; each failed step multiplies it by 10, each success by 0.1
_DAMPING: dict[int, NDArray[np.float64]] = {}  # k -> 1 + LAMBDA0 10^k on the diagonal, 1 off it


def _damping(k: int) -> NDArray[np.float64]:
    """The (6, 6) factor Marquardt's damping multiplies ``J^T W J`` by, for ``LAMBDA0 10^k``."""
    F = _DAMPING.get(k)
    if F is None:
        F = _DAMPING.setdefault(k, 1.0 + (_LAMBDA0 * 10.0**k) * _EYE6)
    return F


class Reprojection:
    """The reprojection problem of ``n`` correspondences through a pinhole camera.

    Args:
        P: (n, 3) float64 object points, mm, C-contiguous.
        uv: (n, 2) float64 image points ``(u, v)``, pixels.
        K: (3, 3) float64 pinhole intrinsics, pixels (skew allowed, ``K[2, 2] == 1``).

    Attributes:
        P: the object points.
        uv_cv: (n, 2) the image points OpenCV's solvers are given (unskewed, see the module).
        K_cv: (3, 3) ``K`` without its skew.
        n: number of correspondences.
    """

    __slots__ = ("P", "uv_cv", "K_cv", "n", "_uv_flat", "_shear", "_proj")

    def __init__(self, P: NDArray[np.float64], uv: NDArray[np.float64], K: NDArray[np.float64]):
        self.P = P
        self.n = P.shape[0]
        skew = float(K[0, 1])
        if skew == 0.0:
            self._shear = 0.0
            self.uv_cv, self.K_cv = uv, K
        else:
            self._shear = skew / float(K[1, 1])
            self.uv_cv = np.ascontiguousarray(uv, dtype=np.float64).copy()
            self.uv_cv[:, 0] -= self._shear * (uv[:, 1] - K[1, 2])
            self.K_cv = K.copy()
            self.K_cv[0, 1] = 0.0
        self._uv_flat = self.uv_cv.reshape(-1)
        self._proj = np.empty((self.n, 1, 2))

    def buffer(self) -> NDArray[np.float64]:
        """An uninitialised (2n, 15) evaluation buffer."""
        return np.empty((2 * self.n, 15))

    def evaluate(self, x: NDArray[np.float64], out: NDArray[np.float64]) -> NDArray[np.float64]:
        """Fill ``out`` (2n, 15) with ``[J | r]`` (its first 7 columns) at the pose ``x`` (6, 1)
        and return it.

        Points at or behind the camera get a finite but meaningless row; :meth:`sq_errors` marks
        them (the sign of ``du/dt_x = fx / z`` tells).
        """
        proj, J = cv2.projectPoints(self.P, x[:3], x[3:], self.K_cv, None, self._proj, out)
        if J is not out:  # OpenCV reallocates an output it cannot use as it is
            out[:] = J
        np.subtract(proj.reshape(-1), self._uv_flat, out=out[:, 6])
        if self._shear:
            out[0::2, :7] += self._shear * out[1::2, :7]
        return out

    def sq_errors(
        self, r: NDArray[np.float64], buf: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], bool]:
        """(n,) squared reprojection errors, px^2, from the residuals ``r`` (2n,) of an
        evaluation ``buf``; ``inf`` for points at or behind the camera. Also whether every point
        is in front."""
        r2 = r * r
        e2 = r2[0::2] + r2[1::2]
        dudtx = buf[0::2, 3]
        if float(np.minimum.reduce(dudtx)) > 0.0:
            return e2, True
        e2[~(dudtx > 0.0)] = np.inf
        return e2, False


def _normal_equations(
    buf: NDArray[np.float64],
    w_rows: NDArray[np.float64] | None,
    whiten: NDArray[np.float64] | None,
) -> NDArray[np.float64]:
    """(7, 7) ``[J | r]^T W [J | r]`` of an evaluation ``buf``: ``J^T W J`` in ``[:6, :6]``,
    ``J^T W r`` in ``[:6, 6]``, the cost ``r^T W r`` in ``[6, 6]``."""
    buf = buf[:, :7]
    if w_rows is not None:
        return (buf * w_rows).T @ buf
    if whiten is not None:
        n = buf.shape[0] // 2
        Bw = np.matmul(whiten, buf.reshape(n, 2, 7)).reshape(2 * n, 7)
        return Bw.T @ Bw
    return buf.T @ buf


def refine_lm(
    prob: Reprojection,
    x: NDArray[np.float64],
    buf: NDArray[np.float64] | None = None,
    *,
    weights: NDArray[np.float64] | None = None,
    whiten: NDArray[np.float64] | None = None,
    max_iterations: int = 20,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Levenberg-Marquardt on ``x = (rvec, t)`` minimising ``sum_i |W_i (proj_i - uv_i)|^2``.

    Args:
        prob: the correspondences and camera.
        x: (6, 1) float64 start pose ``(rvec, t_mm)``.
        buf: optional (2n, 15) evaluation of ``prob`` at ``x`` (reused, not recomputed; it
            may be overwritten: the caller gives it up).
        weights: optional (n,) weights >= 0: ``W_i = sqrt(weights[i]) I`` (weighted least
            squares; 0 leaves a point out).
        whiten: optional (n, 2, 2) ``W_i`` (e.g. the transposed Cholesky factor of an inverse
            covariance: the Mahalanobis error). Neither: unweighted.
        max_iterations: most LM steps.

    Returns:
        ``(x, r, buf)``: the refined (6, 1) pose, the (2n,) residuals at it (pixels; from the
        last evaluation, or its first-order update when the last step was taken without one) and
        the last (2n, 15) evaluation (its Jacobian signs tell which points are in front).
    """
    n = prob.n
    w_rows = None if weights is None else weights.repeat(2).reshape(2 * n, 1)
    if buf is None:
        buf = prob.evaluate(x, prob.buffer())
    spare = prob.buffer()
    M = _normal_equations(buf, w_rows, whiten)
    cost = float(M[6, 6])
    k = 0  # the damping is LAMBDA0 10^k
    tiny = 1e-24 * n  # a noise-free fit: nothing left to reduce
    for _ in range(max_iterations):
        if cost <= tiny:
            break
        H = M[:6, :6] * _damping(k) + _TINY_EYE6
        ok, sol = cv2.solve(H, M[:6, 6:7], flags=cv2.DECOMP_CHOLESKY)
        if not ok:
            ok, sol = cv2.solve(H, M[:6, 6:7], flags=cv2.DECOMP_SVD)
        x_new = x - sol  # the step is -sol
        s0, s1, s2, s3, s4, s5 = sol.ravel().tolist()
        z = abs(float(x[5, 0]))
        if (
            s0 * s0 + s1 * s1 + s2 * s2 < _STEP_TOL**2
            and s3 * s3 + s4 * s4 + s5 * s5 < (_STEP_TOL * (1.0 + z)) ** 2
        ):
            # Near the minimum a step this small leaves an error far below it (quadratically so
            # for a zero-residual fit): take it, with the residuals' first-order update instead
            # of one more evaluation.
            r = buf[:, 6] - buf[:, :6] @ sol[:, 0]
            return x_new, r, buf
        new = prob.evaluate(x_new, spare)
        M_new = _normal_equations(new, w_rows, whiten)
        cost_new = float(M_new[6, 6])
        if math.isfinite(cost_new) and cost_new < cost:
            decrease = cost - cost_new
            spare, buf = buf, new
            x, M, cost = x_new, M_new, cost_new
            k -= 1
            if decrease <= 1e-12 * (cost + decrease):
                break
        else:
            k += 1
            if k > 15:  # damping above 1e12: no step reduces the cost
                break
    return x, buf[:, 6].copy(), buf


def sq_errors_batch(
    P: NDArray[np.float64],
    uv: NDArray[np.float64],
    K: NDArray[np.float64],
    R: NDArray[np.float64],
    t: NDArray[np.float64],
) -> NDArray[np.float64]:
    """(H, n) squared reprojection errors (px^2) of ``P`` (n, 3) against ``uv`` (n, 2) through
    ``K`` (3, 3, skew included) for a stack of H poses ``R`` (H, 3, 3), ``t`` (H, 3) mm; ``inf``
    at or behind the camera. One 2-D product ``P @ [K R_1 | ... | K R_H]`` does all poses."""
    H = R.shape[0]
    Y = (P @ (K @ R).reshape(3 * H, 3).T).reshape(-1, H, 3) + t @ K.T  # (n, H, 3)
    z = Y[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        du = Y[..., 0] / z - uv[:, 0:1]
        dv = Y[..., 1] / z - uv[:, 1:2]
    e2 = du * du + dv * dv
    e2[~(z > 0)] = np.inf
    return e2.T


def rotations(rv: NDArray[np.float64]) -> NDArray[np.float64]:
    """(H, 3, 3) rotation matrices of (H, 3) Rodrigues vectors (``cv2.Rodrigues``, batched)."""
    theta = np.sqrt(np.add.reduce(rv * rv, axis=1))
    small = theta < 1e-12
    k = rv / np.where(small, 1.0, theta)[:, None]
    c, s = np.cos(theta), np.sin(theta)
    kx, ky, kz = k[:, 0], k[:, 1], k[:, 2]
    R = (1.0 - c)[:, None, None] * (k[:, :, None] * k[:, None, :])
    R[:, 0, 0] += c
    R[:, 1, 1] += c
    R[:, 2, 2] += c
    R[:, 0, 1] -= s * kz
    R[:, 1, 0] += s * kz
    R[:, 0, 2] += s * ky
    R[:, 2, 0] -= s * ky
    R[:, 1, 2] -= s * kx
    R[:, 2, 1] += s * kx
    return R
