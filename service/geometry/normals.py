"""Surface normals of a point sample, from the covariance of each point's nearest neighbours.

The normal at a point is the eigenvector of the smallest eigenvalue of its neighbourhood's
covariance (PCA, Hoppe et al. 1992). ``np.linalg.eigh`` on thousands of 3x3 matrices costs
milliseconds, so the eigenvalue comes in closed form (the trigonometric solution of the
characteristic cubic, Smith 1961) and the eigenvector as the longest cross product of two rows
of ``C - lambda I``, all as whole-array operations.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from service.errors import DegenerateInput, ShapeError
from service.geometry._guards import as_points

__all__ = ["estimate_normals", "smallest_eigenvectors"]


def estimate_normals(pts_mm: ArrayLike, *, neighbours: int = 8) -> NDArray[np.float64]:
    """Unit normals of a point sample of a surface (the sign of each is arbitrary).

    Args:
        pts_mm: (M, 3) points, any frame and length unit (mm by convention).
        neighbours: points in each neighbourhood, the point itself included (>= 3).

    Returns:
        (M, 3) float64 unit normals in the frame of ``pts_mm``; a zero row where the
        neighbourhood has no preferred direction (coincident points). Collinear neighbours get
        some normal of their line.

    Raises:
        ShapeError: ``pts_mm`` not (M, 3) and finite, or ``neighbours < 3``.
        DegenerateInput: fewer than 3 points.
    """
    P = as_points(pts_mm, 3, "pts_mm")
    if neighbours < 3:
        raise ShapeError(f"neighbours must be >= 3, got {neighbours}", field="neighbours")
    if P.shape[0] < 3:
        raise DegenerateInput("normals need at least 3 points", field="pts_mm")
    k = min(int(neighbours), P.shape[0])
    _, nn = cKDTree(P).query(P, k=k)
    # (an overflowing distance reads as no neighbour, index M: the point itself instead)
    nb = P[np.where(nn < P.shape[0], nn, np.arange(P.shape[0])[:, None])]  # (M, k, 3)
    nb -= np.einsum("mki->mi", nb)[:, None, :] * (1.0 / k)
    return smallest_eigenvectors(np.matmul(nb.transpose(0, 2, 1), nb))


def smallest_eigenvectors(C: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 3) unit eigenvectors of the smallest eigenvalue of symmetric (N, 3, 3) matrices ``C``
    (positive semi-definite, e.g. covariances), sign arbitrary; a zero row where every direction
    is one (``C`` a multiple of the identity, or 0). For a double smallest eigenvalue (collinear
    neighbours) it is one of the eigenvectors."""
    a, b, c = C[:, 0, 0], C[:, 1, 1], C[:, 2, 2]
    d, e, f = C[:, 0, 1], C[:, 0, 2], C[:, 1, 2]
    q = (a + b + c) * (1.0 / 3.0)
    aq, bq, cq = a - q, b - q, c - q
    p1 = d * d + e * e + f * f
    p = np.sqrt((aq * aq + bq * bq + cq * cq + 2.0 * p1) * (1.0 / 6.0))
    safe_p = np.where(p > 0, p, 1.0)
    det = aq * (bq * cq - f * f) - d * (d * cq - f * e) + e * (d * f - bq * e)
    r = np.clip(det / (2.0 * safe_p**3), -1.0, 1.0)
    lam = q + 2.0 * p * np.cos(np.arccos(r) * (1.0 / 3.0) + 2.0 * math.pi / 3.0)
    # rows of C - lam I, r0 = (al, d, e), r1 = (d, bl, f), r2 = (e, f, cl), span the plane
    # orthogonal to the eigenvector: take the longest of their pairwise cross products
    al, bl, cl = a - lam, b - lam, c - lam
    c01 = np.stack([d * f - e * bl, e * d - al * f, al * bl - d * d], axis=1)
    c02 = np.stack([d * cl - e * f, e * e - al * cl, al * f - d * e], axis=1)
    c12 = np.stack([bl * cl - f * f, f * e - d * cl, d * f - bl * e], axis=1)
    n01, n02, n12 = (np.einsum("ij,ij->i", v, v) for v in (c01, c02, c12))
    v = np.where((n01 >= n02)[:, None], c01, c02)
    n2 = np.maximum(n01, n02)
    v = np.where((n12 > n2)[:, None], c12, v)
    n2 = np.maximum(n2, n12)
    # a cross product this small relative to the matrix's scale: no unique smallest direction
    scale = np.maximum(np.abs(a) + np.abs(b) + np.abs(c), 1e-300)
    ok = n2 > (1e-12 * scale * scale) ** 2
    return np.where(ok[:, None], v / np.sqrt(np.where(ok, n2, 1.0))[:, None], 0.0)
