"""Pose solvers that need no start, compiled (numba): Grunert's P3P for RANSAC's minimal
samples and POSIT for a seed from all points; see :mod:`~service.geometry.pnp_kernels` for the
conventions and :mod:`~service.geometry._jit` for the compilation."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from service.geometry._jit import kernel

__all__ = ["p3p", "posit"]

# POSIT stops when no point's perspective correction (its depth relative to the reference
# point's) changes by more than this: ~0.1 px on a 1000 px focal length, left to LM
_POSIT_TOL = 1e-4


@kernel
def _largest_cubic_root(a: float, b: float, c: float) -> float:
    """The largest real root of ``x^3 + a x^2 + b x + c`` (Cardano, or the trigonometric form
    when there are three), polished by Newton's method."""
    Q = (a * a - 3.0 * b) / 9.0
    R = (2.0 * a * a * a - 9.0 * a * b + 27.0 * c) / 54.0
    if R * R < Q * Q * Q:
        sq = math.sqrt(Q)
        th = math.acos(max(-1.0, min(1.0, R / (sq * sq * sq))))
        x = -2.0 * sq * math.cos((th - 2.0 * math.pi) / 3.0) - a / 3.0
    else:
        A = -math.copysign(1.0, R) * (abs(R) + math.sqrt(R * R - Q * Q * Q)) ** (1.0 / 3.0)
        x = A + (Q / A if A != 0.0 else 0.0) - a / 3.0
    for _ in range(2):
        f = ((x + a) * x + b) * x + c
        df = (3.0 * x + 2.0 * a) * x + b
        if df == 0.0:
            break
        x -= f / df
    return x


@kernel
def _quartic_real_roots(q: NDArray[np.float64], out: NDArray[np.float64]) -> int:
    """The real roots of ``q[4] x^4 + ... + q[0]`` (``q[4] != 0``) into ``out`` (4,): Ferrari's
    method (depressed quartic, resolvent cubic, two quadratics), each root polished by Newton's
    method on the quartic; a quadratic's slightly negative discriminant counts as a double
    root (noise around a tangency). Returns how many."""
    A, B, C, D = q[3] / q[4], q[2] / q[4], q[1] / q[4], q[0] / q[4]
    # x = y - A / 4: y^4 + p y^2 + r1 y + r0
    A2 = A * A
    p = B - 0.375 * A2
    r1 = C - 0.5 * A * B + 0.125 * A2 * A
    r0 = D - 0.25 * A * C + A2 * B / 16.0 - 3.0 * A2 * A2 / 256.0
    count = 0
    scale = 1.0 + abs(p) + math.sqrt(abs(r0))
    if abs(r1) < 1e-14 * scale * scale * scale:
        # biquadratic: y^2 = (-p +- sqrt(p^2 - 4 r0)) / 2
        disc = p * p - 4.0 * r0
        if disc >= 0.0:
            for y2 in ((-p + math.sqrt(disc)) * 0.5, (-p - math.sqrt(disc)) * 0.5):
                if y2 >= 0.0:
                    y = math.sqrt(y2)
                    out[count], out[count + 1] = y - 0.25 * A, -y - 0.25 * A
                    count += 2
    else:
        # (y^2 + p/2 + m)^2 = 2 m (y - r1 / (4 m))^2 with m the resolvent cubic's root
        m = _largest_cubic_root(p, 0.25 * p * p - r0, -0.125 * r1 * r1)
        if m > 0.0:
            sq = math.sqrt(2.0 * m)
            for sgn in (1.0, -1.0):
                # y^2 - sgn sq y + (p / 2 + m + sgn r1 / (2 sq)) = 0
                c0 = 0.5 * p + m + sgn * r1 / (2.0 * sq)
                disc = sq * sq - 4.0 * c0
                if disc < 0.0:
                    if disc < -1e-9 * (sq * sq + abs(c0)):
                        continue
                    disc = 0.0
                root = math.sqrt(disc)
                out[count], out[count + 1] = (
                    0.5 * (sgn * sq + root) - 0.25 * A,
                    0.5 * (sgn * sq - root) - 0.25 * A,
                )
                count += 2
    for k in range(count):
        x = out[k]
        for _ in range(2):
            f = (((q[4] * x + q[3]) * x + q[2]) * x + q[1]) * x + q[0]
            df = ((4.0 * q[4] * x + 3.0 * q[3]) * x + 2.0 * q[2]) * x + q[1]
            if df == 0.0:
                break
            x -= f / df
        out[k] = x
    return count


@kernel
def _cross(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """The cross product of two 3-vectors (np.cross costs more than this, compiled or not)."""
    x = a[1] * b[2] - a[2] * b[1]
    return np.array([x, a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@kernel
def _frame(
    p0: NDArray[np.float64], p1: NDArray[np.float64], p2: NDArray[np.float64]
) -> NDArray[np.float64]:
    """(3, 3) orthonormal frame (columns) of a triangle: its first side, the normal, and the
    third direction; zero columns for a degenerate triangle."""
    F = np.zeros((3, 3))
    e1 = p1 - p0
    n1 = math.sqrt(e1 @ e1)
    if not n1 > 0.0:
        return F
    e1 /= n1
    d = p2 - p0
    e3 = _cross(e1, d)
    n3 = math.sqrt(e3 @ e3)
    if not n3 > 0.0:
        return F
    e3 /= n3
    e2 = _cross(e3, e1)
    F[:, 0], F[:, 1], F[:, 2] = e1, e2, e3
    return F


@kernel
def p3p(
    P3: NDArray[np.float64], rays: NDArray[np.float64]
) -> tuple[int, NDArray[np.float64], NDArray[np.float64]]:
    """Grunert's P3P (Haralick et al. 1994, section 2): the poses that put the object points
    ``P3`` (3, 3) mm on the unit ``rays`` (3, 3) (camera frame, one per row).

    With the distances along the rays ``s2 = u s1`` and ``s3 = v s1``, the law of cosines in the
    three triangles through the camera centre gives ``u`` as a rational function of ``v`` and a
    quartic in ``v``; its coefficients are multiplied out here rather than written down. Each
    positive real root gives the camera-frame triangle, and the pose aligns the object
    triangle's frame with it. Returns ``(count, Rs (4, 3, 3), ts (4, 3))``, at most 4 poses."""
    Rs = np.empty((4, 3, 3))
    ts = np.empty((4, 3))
    d12, d02, d01 = P3[1] - P3[2], P3[0] - P3[2], P3[0] - P3[1]
    a2, b2, c2 = d12 @ d12, d02 @ d02, d01 @ d01
    if not (a2 > 0.0 and b2 > 0.0 and c2 > 0.0):
        return 0, Rs, ts
    ca, cb, cg = rays[1] @ rays[2], rays[0] @ rays[2], rays[0] @ rays[1]
    k = (a2 - c2) / b2
    # u(v) = N(v) / D(v), coefficients lowest degree first
    n0, n1, n2 = 1.0 + k, -2.0 * k * cb, k - 1.0
    d0, d1 = 2.0 * cg, -2.0 * ca
    # (1 + u^2 - 2 u cos g) - (c^2 / b^2)(1 + v^2 - 2 v cos b) = 0, times D^2:
    # N^2 - 2 cos g N D + D^2 - (c^2 / b^2)(1 - 2 cos b v + v^2) D^2
    e0, e1, e2 = d0 * d0, 2.0 * d0 * d1, d1 * d1  # D^2
    f = c2 / b2
    q = np.empty(5)
    q[0] = n0 * n0 - 2.0 * cg * n0 * d0 + e0 - f * e0
    q[1] = 2.0 * n0 * n1 - 2.0 * cg * (n0 * d1 + n1 * d0) + e1 - f * (e1 - 2.0 * cb * e0)
    q[2] = (
        n1 * n1
        + 2.0 * n0 * n2
        - 2.0 * cg * (n1 * d1 + n2 * d0)
        + e2
        - f * (e2 - 2.0 * cb * e1 + e0)
    )
    q[3] = 2.0 * n1 * n2 - 2.0 * cg * n2 * d1 - f * (e1 - 2.0 * cb * e2)
    q[4] = n2 * n2 - f * e2
    count = 0
    if not abs(q[4]) > 1e-12 * (abs(q[0]) + abs(q[1]) + abs(q[2]) + abs(q[3])):
        return 0, Rs, ts
    Fo = _frame(P3[0], P3[1], P3[2])
    roots = np.empty(4)
    for j in range(_quartic_real_roots(q, roots)):
        v = roots[j]
        if not v > 0.0:
            continue
        den = d0 + d1 * v
        if den == 0.0:
            continue
        u = (n0 + n1 * v + n2 * v * v) / den
        den1 = 1.0 + v * v - 2.0 * v * cb
        if not (u > 0.0 and den1 > 0.0):
            continue
        s1 = math.sqrt(b2 / den1)
        Fc = _frame(s1 * rays[0], u * s1 * rays[1], v * s1 * rays[2])
        R = Fc @ Fo.T
        Rs[count] = R
        ts[count] = s1 * rays[0] - R @ P3[0]
        count += 1
    return count, Rs, ts


@kernel
def posit(
    P: NDArray[np.float64],
    uv: NDArray[np.float64],
    K: NDArray[np.float64],
    w: NDArray[np.float64],
    iterations: int,
) -> tuple[bool, NDArray[np.float64], NDArray[np.float64]]:
    """POSIT (DeMenthon & Davis 1995): the pose of non-coplanar object points from their images
    by scaled orthographic projections corrected for perspective, iterated; weighted by ``w``
    (n,) >= 0 and with the weighted centroid of the points as the reference point.

    Each iteration solves two linear least-squares problems with the same (4, 4) normal matrix
    (one factorisation for all iterations) for the first two rows of ``R`` scaled by ``1 / t_z``;
    it converges in a few iterations when the object is small against its distance, as a
    keypoint crop is. Returns ``(ok, R, t)``; not ok for coplanar or too few weighted points."""
    n = P.shape[0]
    x = np.empty(n)
    y = np.empty(n)
    for i in range(n):  # normalised image coordinates, K^-1 (u, v, 1) of a pinhole K
        y[i] = (uv[i, 1] - K[1, 2]) / K[1, 1]
        x[i] = (uv[i, 0] - K[0, 2] - K[0, 1] * y[i]) / K[0, 0]
    ws = 0.0
    c = np.zeros(3)
    for i in range(n):
        ws += w[i]
        c += w[i] * P[i]
    R = np.eye(3)
    t = np.zeros(3)
    if not ws > 0.0:
        return False, R, t
    c /= ws
    Q = P - c
    A = np.zeros((4, 4))
    for i in range(n):
        for a in range(3):
            for b in range(3):
                A[a, b] += w[i] * Q[i, a] * Q[i, b]
            A[a, 3] += w[i] * Q[i, a]
        A[3, 3] += w[i]
    for a in range(3):
        A[3, a] = A[a, 3]
    for a in range(4):  # numba's LAPACK calls raise on a non-finite matrix: overflowed inputs
        for b in range(4):
            if not math.isfinite(A[a, b]):
                return False, R, t
    # coplanar (or collinear) points leave the 3 x 3 scatter block singular
    scatter = A[:3, :3]
    size = (np.trace(scatter) / 3.0) ** 3
    if not (math.isfinite(size) and abs(np.linalg.det(scatter)) > 1e-9 * size):
        return False, R, t
    Ainv = np.linalg.inv(A)  # once: every iteration solves with the same matrix
    eps = np.zeros(n)
    bx = np.empty(4)
    by = np.empty(4)
    tz = 1.0
    for _ in range(iterations):
        bx[:] = 0.0
        by[:] = 0.0
        for i in range(n):
            fx_, fy_ = w[i] * x[i] * (1.0 + eps[i]), w[i] * y[i] * (1.0 + eps[i])
            for a in range(3):
                bx[a] += fx_ * Q[i, a]
                by[a] += fy_ * Q[i, a]
            bx[3] += fx_
            by[3] += fy_
        I4 = Ainv @ bx
        J4 = Ainv @ by
        s1 = math.sqrt(I4[0] ** 2 + I4[1] ** 2 + I4[2] ** 2)
        s2 = math.sqrt(J4[0] ** 2 + J4[1] ** 2 + J4[2] ** 2)
        if not (s1 > 0.0 and s2 > 0.0):
            return False, R, t
        r1 = I4[:3] / s1
        r2 = J4[:3] / s2
        # the nearest orthonormal pair: split the angle error between the two rows
        r3 = _cross(r1, r2)
        r3 /= math.sqrt(r3 @ r3)
        m = r1 + r2
        m /= math.sqrt(m @ m)
        d = _cross(r3, m)  # perpendicular to m in the rows' plane
        d /= math.sqrt(d @ d)
        r1 = (m - d) / math.sqrt(2.0)
        r2 = (m + d) / math.sqrt(2.0)
        tz = 2.0 / (s1 + s2)
        change = 0.0
        for i in range(n):
            e = (r3[0] * Q[i, 0] + r3[1] * Q[i, 1] + r3[2] * Q[i, 2]) / tz
            change = max(change, abs(e - eps[i]))
            eps[i] = e
        R[0], R[1], R[2] = r1, r2, r3
        t[0], t[1], t[2] = I4[3] * tz, J4[3] * tz, tz
        if change < _POSIT_TOL:
            break
    t -= R @ c
    return math.isfinite(t[0] + t[1] + t[2]) and tz > 0.0, R, t
