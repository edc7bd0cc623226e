"""Compiled inner loops of the PnP solvers (numba): reprojection errors, weighted
Levenberg-Marquardt, the P3P hypotheses of a RANSAC chunk with their MSAC scores and the input
spread check; the 6 x 6 solve and the Rodrigues rotation are shared with the depth ICP.

A PnP problem of 9 keypoints is a few hundred floating-point operations; in numpy every one of
the few dozen array calls that carry them costs a microsecond or more of call overhead, which is
what :mod:`~service.geometry.pnp` used to spend its time on (a refinement took ~50 us, a RANSAC
of 37 minimal samples ~1.7 ms). Here each is one call into machine code that releases the GIL
(``nogil``), so the solves of concurrent requests run side by side on the worker threads.

Conventions as in :mod:`~service.geometry.pnp`: object points ``P`` (n, 3) mm, image points
``uv`` (n, 2) pixels, ``K`` (3, 3) pinhole intrinsics (skew allowed, ``K[2, 2] == 1``), a pose
maps object to camera ``Y = R @ P + t`` (mm). The functions are pure. How they are compiled and
cached: :mod:`~service.geometry._jit`; the service's warm-up calls :func:`warm_up`, so that no
request pays the compilation.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from service.geometry._jit import kernel
from service.geometry.pnp_minimal import p3p, posit

__all__ = [
    "p3p_chunk_best",
    "refine_lm",
    "refine_lm_weighted",
    "rotation_matrix",
    "solve6",
    "spread",
    "sq_errors",
    "warm_up",
]

# LM stops after a step below this (rad; and times the depth, mm): converged to ~1e-9 px on a
# noise-free fit. A compiled iteration costs well under a microsecond for a few keypoints, so
# the refinement runs to the optimum instead of stopping where the error is merely small.
_STEP_TOL = 1e-8
_LAMBDA0 = 1e-3  # Marquardt's first damping; x10 after a failed step, x0.1 after a success
_LAMBDA_MAX = 1e12  # no step reduces the cost any more


@kernel
def rotation_matrix(rvec: NDArray[np.float64]) -> NDArray[np.float64]:
    """(3, 3) rotation of the Rodrigues vector ``rvec`` (3,) (axis times angle, rad)."""
    x, y, z = rvec[0], rvec[1], rvec[2]
    th = math.sqrt(x * x + y * y + z * z)
    R = np.eye(3)
    if th < 1e-12:  # first order: I + [rvec]x
        R[0, 1], R[0, 2], R[1, 0] = -z, y, z
        R[1, 2], R[2, 0], R[2, 1] = -x, -y, x
        return R
    kx, ky, kz = x / th, y / th, z / th
    c, s = math.cos(th), math.sin(th)
    v = 1.0 - c
    R[0, 0], R[0, 1], R[0, 2] = c + kx * kx * v, kx * ky * v - kz * s, kx * kz * v + ky * s
    R[1, 0], R[1, 1], R[1, 2] = ky * kx * v + kz * s, c + ky * ky * v, ky * kz * v - kx * s
    R[2, 0], R[2, 1], R[2, 2] = kz * kx * v - ky * s, kz * ky * v + kx * s, c + kz * kz * v
    return R


@kernel
def camera_point(
    P: NDArray[np.float64], i: int, R: NDArray[np.float64], t: NDArray[np.float64]
) -> tuple[float, float, float]:
    """Row ``i`` of the (n, 3) object points ``P`` in the camera frame: ``R P[i] + t``."""
    px, py, pz = P[i, 0], P[i, 1], P[i, 2]
    X = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]
    Y = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]
    Z = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
    return X, Y, Z


@kernel
def sq_errors(
    P: NDArray[np.float64],
    uv: NDArray[np.float64],
    K: NDArray[np.float64],
    R: NDArray[np.float64],
    t: NDArray[np.float64],
) -> NDArray[np.float64]:
    """(n,) squared reprojection errors, px^2, of the pose ``(R, t)``; ``inf`` for points at or
    behind the camera (and NaN where the pose is not finite)."""
    n = P.shape[0]
    e2 = np.empty(n)
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    for i in range(n):
        X, Y, Z = camera_point(P, i, R, t)
        if Z > 0.0:
            xn, yn = X / Z, Y / Z
            du = fx * xn + s * yn + cx - uv[i, 0]
            dv = fy * yn + cy - uv[i, 1]
            e2[i] = du * du + dv * dv
        elif Z <= 0.0:
            e2[i] = np.inf
        else:
            e2[i] = np.nan
    return e2


@kernel
def spread(P: NDArray[np.float64], uv: NDArray[np.float64]) -> tuple[float, float, float]:
    """How the points spread: the trace and the second invariant of the object points' (n, 3)
    scatter matrix, and the image points' (n, 2) summed squared deviation from their mean
    (px^2). The second invariant (the sum of the products of the eigenvalue pairs) is (near) zero
    relative to trace^2 iff at most one direction has spread: the points are collinear."""
    n = P.shape[0]
    m = np.zeros(5)
    for i in range(n):
        m[0] += P[i, 0]
        m[1] += P[i, 1]
        m[2] += P[i, 2]
        m[3] += uv[i, 0]
        m[4] += uv[i, 1]
    m /= n
    a = b = d = e = f = g = h = 0.0
    for i in range(n):
        x, y, z = P[i, 0] - m[0], P[i, 1] - m[1], P[i, 2] - m[2]
        u, v = uv[i, 0] - m[3], uv[i, 1] - m[4]
        a += x * x
        b += x * y
        d += x * z
        e += y * y
        f += y * z
        g += z * z
        h += u * u + v * v
    return a + e + g, a * e + a * g + e * g - b * b - d * d - f * f, h


@kernel
def _normal_equations(
    P: NDArray[np.float64],
    uv: NDArray[np.float64],
    K: NDArray[np.float64],
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    W: NDArray[np.float64],
    H: NDArray[np.float64],
    g: NDArray[np.float64],
    r: NDArray[np.float64],
) -> float:
    """Fill ``H`` (6, 6) = ``J^T W^T W J``, ``g`` (6,) = ``J^T W^T W r`` and the residuals ``r``
    (2n,) (projection - observation, px; rows ``2i``, ``2i + 1`` = u, v of point i) at the pose
    ``(R, t)``, and return the cost ``sum |W_i r_i|^2``. ``J`` is the derivative by the
    left-multiplied rotation increment ``omega`` (``R -> exp([omega]x) R``) and by ``t``."""
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    H[:, :] = 0.0
    g[:] = 0.0
    cost = 0.0
    j0 = np.empty(6)
    j1 = np.empty(6)
    for i in range(P.shape[0]):
        px, py, pz = P[i, 0], P[i, 1], P[i, 2]
        qx = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz  # R p: the point about the camera origin
        qy = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz
        qz = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz
        X, Y, Z = qx + t[0], qy + t[1], qz + t[2]
        iz = 1.0 / Z
        xn, yn = X * iz, Y * iz
        ru = fx * xn + s * yn + cx - uv[i, 0]
        rv = fy * yn + cy - uv[i, 1]
        r[2 * i], r[2 * i + 1] = ru, rv
        # d(u, v)/dY, then dY/domega = -[q]x and dY/dt = I
        a00, a01, a02 = fx * iz, s * iz, -(fx * xn + s * yn) * iz
        a11, a12 = fy * iz, -fy * yn * iz
        u0, u1, u2 = a02 * qy - a01 * qz, a00 * qz - a02 * qx, a01 * qx - a00 * qy
        v0, v1, v2 = a12 * qy - a11 * qz, -a12 * qx, a11 * qx
        w00, w01, w10, w11 = W[i, 0, 0], W[i, 0, 1], W[i, 1, 0], W[i, 1, 1]
        j0[0], j0[1], j0[2] = w00 * u0 + w01 * v0, w00 * u1 + w01 * v1, w00 * u2 + w01 * v2
        j0[3], j0[4], j0[5] = w00 * a00, w00 * a01 + w01 * a11, w00 * a02 + w01 * a12
        j1[0], j1[1], j1[2] = w10 * u0 + w11 * v0, w10 * u1 + w11 * v1, w10 * u2 + w11 * v2
        j1[3], j1[4], j1[5] = w10 * a00, w10 * a01 + w11 * a11, w10 * a02 + w11 * a12
        e0 = w00 * ru + w01 * rv
        e1 = w10 * ru + w11 * rv
        cost += e0 * e0 + e1 * e1
        for a in range(6):
            g[a] += j0[a] * e0 + j1[a] * e1
            for b in range(a, 6):
                H[a, b] += j0[a] * j0[b] + j1[a] * j1[b]
    for a in range(6):
        for b in range(a):
            H[a, b] = H[b, a]
    return cost


@kernel
def solve6(A: NDArray[np.float64], b: NDArray[np.float64], x: NDArray[np.float64]) -> bool:
    """Solve ``A x = b`` (6 x 6, overwriting ``A`` and ``b``) by Gaussian elimination with
    partial pivoting; False when ``A`` is singular or the solution is not finite."""
    n = 6
    for c in range(n):
        p = c
        for k in range(c + 1, n):
            if abs(A[k, c]) > abs(A[p, c]):
                p = k
        if not abs(A[p, c]) > 0.0:
            return False
        if p != c:
            for k in range(n):
                A[c, k], A[p, k] = A[p, k], A[c, k]
            b[c], b[p] = b[p], b[c]
        for k in range(c + 1, n):
            f = A[k, c] / A[c, c]
            for m in range(c, n):
                A[k, m] -= f * A[c, m]
            b[k] -= f * b[c]
    for c in range(n - 1, -1, -1):
        acc = b[c]
        for k in range(c + 1, n):
            acc -= A[c, k] * x[k]
        x[c] = acc / A[c, c]
    for c in range(n):  # noqa: SIM110 - a generator in all() does not compile in nopython mode
        if not math.isfinite(x[c]):
            return False
    return True


@kernel
def refine_lm(
    P: NDArray[np.float64],
    uv: NDArray[np.float64],
    K: NDArray[np.float64],
    R0: NDArray[np.float64],
    t0: NDArray[np.float64],
    W: NDArray[np.float64],
    max_iterations: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Levenberg-Marquardt from the pose ``(R0, t0)`` minimising
    ``sum_i |W_i (proj_i - uv_i)|^2``.

    ``W`` (n, 2, 2) weighs each point's residual (``sqrt(w_i) I`` for weighted least squares, the
    transposed Cholesky factor of an inverse covariance for the Mahalanobis error, 0 to leave a
    point out). Marquardt damping ``H + lambda diag(H)``; stops after ``max_iterations`` steps,
    on a step under 1e-8 rad and 1e-8 (1 + |t_z|) mm, on a relative cost decrease under 1e-12,
    or when no damping up to 1e12 reduces the cost. Returns ``(R, t, e2)``: the pose and the
    (n,) squared reprojection errors at it (:func:`sq_errors`)."""
    n = P.shape[0]
    R, t = R0.copy(), t0.copy()
    H, g, r = np.empty((6, 6)), np.empty(6), np.empty(2 * n)
    Hn, gn, rn = np.empty((6, 6)), np.empty(6), np.empty(2 * n)
    A, b, d, w = np.empty((6, 6)), np.empty(6), np.empty(6), np.empty(3)
    cost = _normal_equations(P, uv, K, R, t, W, H, g, r)
    lam = _LAMBDA0
    tiny = 1e-24 * n  # a noise-free fit: nothing left to reduce
    for _ in range(max_iterations):
        if not cost > tiny:  # NaN included: nothing to do from a non-finite pose
            break
        A[:, :] = H
        for a in range(6):
            A[a, a] = H[a, a] * (1.0 + lam) + 1e-12
        b[:] = g
        if not solve6(A, b, d):
            break
        w[0], w[1], w[2] = -d[0], -d[1], -d[2]
        Rn = rotation_matrix(w) @ R
        tn = t - d[3:]
        small = (
            d[0] * d[0] + d[1] * d[1] + d[2] * d[2] < _STEP_TOL * _STEP_TOL
            and d[3] * d[3] + d[4] * d[4] + d[5] * d[5] < (_STEP_TOL * (1.0 + abs(t[2]))) ** 2
        )
        cn = _normal_equations(P, uv, K, Rn, tn, W, Hn, gn, rn)
        if math.isfinite(cn) and cn < cost:
            decrease = cost - cn
            R, t, cost = Rn, tn, cn
            H[:, :] = Hn
            g[:] = gn
            r[:] = rn
            if small or decrease <= 1e-12 * (cost + decrease):
                break
            lam *= 0.1
        elif small:
            break
        else:
            lam *= 10.0
            if lam > _LAMBDA_MAX:
                break
    return R, t, sq_errors(P, uv, K, R, t)


@kernel
def refine_lm_weighted(
    P: NDArray[np.float64],
    uv: NDArray[np.float64],
    K: NDArray[np.float64],
    R0: NDArray[np.float64],
    t0: NDArray[np.float64],
    w: NDArray[np.float64],
    max_iterations: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """:func:`refine_lm` with ``W_i = sqrt(w_i) I`` (weighted least squares, ``w`` (n,) >= 0)."""
    W = np.zeros((P.shape[0], 2, 2))
    for i in range(P.shape[0]):
        W[i, 0, 0] = W[i, 1, 1] = math.sqrt(w[i])
    return refine_lm(P, uv, K, R0, t0, W, max_iterations)


@kernel
def p3p_chunk_best(
    P: NDArray[np.float64],
    uv: NDArray[np.float64],
    K: NDArray[np.float64],
    samples: NDArray[np.int64],
    thr2: float,
) -> tuple[float, NDArray[np.float64], NDArray[np.float64]]:
    """The best of every P3P pose of the 3-point ``samples`` (m, 3) (rows of ``P``/``uv``) by
    MSAC cost ``sum_i min(e_i^2, thr2)`` over all n points: ``(cost, R, t)``, cost ``inf``
    when no sample gives a pose."""
    n = P.shape[0]
    rays = np.empty((n, 3))
    for i in range(n):  # K^-1 (u, v, 1) of a pinhole K, normalised
        y = (uv[i, 1] - K[1, 2]) / K[1, 1]
        x = (uv[i, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        norm = math.sqrt(x * x + y * y + 1.0)
        rays[i, 0], rays[i, 1], rays[i, 2] = x / norm, y / norm, 1.0 / norm
    best, R_best, t_best = np.inf, np.eye(3), np.zeros(3)
    P3 = np.empty((3, 3))
    r3 = np.empty((3, 3))
    for m in range(samples.shape[0]):
        for j in range(3):
            P3[j] = P[samples[m, j]]
            r3[j] = rays[samples[m, j]]
        count, Rs, ts = p3p(P3, r3)
        for h in range(count):
            cost = _msac_cost(P, uv, K, Rs[h], ts[h], thr2, best)
            if cost < best:  # NaN never
                best, R_best, t_best = cost, Rs[h].copy(), ts[h].copy()
    return best, R_best, t_best


@kernel
def _msac_cost(
    P: NDArray[np.float64],
    uv: NDArray[np.float64],
    K: NDArray[np.float64],
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    thr2: float,
    bound: float,
) -> float:
    """``sum_i min(e_i^2, thr2)`` of the pose ``(R, t)`` (a point at or behind the camera costs
    ``thr2``), or any value >= ``bound`` once the partial sum reaches it."""
    fx, s, cx, fy, cy = K[0, 0], K[0, 1], K[0, 2], K[1, 1], K[1, 2]
    cost = 0.0
    for i in range(P.shape[0]):
        px, py, pz = P[i, 0], P[i, 1], P[i, 2]
        Z = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
        e2 = thr2
        if Z > 0.0:
            xn = (R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]) / Z
            yn = (R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]) / Z
            du = fx * xn + s * yn + cx - uv[i, 0]
            dv = fy * yn + cy - uv[i, 1]
            e2 = min(du * du + dv * dv, thr2)
        elif not Z <= 0.0:
            return np.nan
        cost += e2
        if cost >= bound:
            return cost
    return cost


def warm_up() -> None:
    """Compile (or load from the cache) every kernel, on a small solvable problem."""
    K = np.array([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]])
    P = np.array([[0.0, 0.0, 0.0], [50.0, 0.0, 0.0], [0.0, 50.0, 0.0], [0.0, 0.0, 50.0]])
    R, t = rotation_matrix(np.array([0.1, -0.2, 0.3])), np.array([5.0, -5.0, 500.0])
    Y = P @ R.T + t
    uv = (Y @ K.T)[:, :2] / Y[:, 2:]
    W = np.zeros((4, 2, 2))
    W[:, 0, 0] = W[:, 1, 1] = 1.0
    refine_lm(P, uv, K, R, t, W, 5)
    refine_lm_weighted(P, uv, K, R, t, np.ones(4), 5)
    sq_errors(P, uv, K, R, t)
    posit(P, uv, K, np.ones(4), 5)
    spread(P, uv)
    p3p_chunk_best(P, uv, K, np.array([[0, 1, 2]], dtype=np.int64), 64.0)
