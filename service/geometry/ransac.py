"""What the RANSAC solvers (:mod:`~service.geometry.pnp`, :mod:`~service.geometry.rigid`) share."""

from __future__ import annotations

import math

__all__ = ["adaptive_iterations"]


def adaptive_iterations(inlier_ratio: float, sample_size: int, confidence: float, cap: int) -> int:
    """Hypotheses to draw so that one minimal sample is all inliers with ``confidence``.

    ``ceil(log(1 - confidence) / log(1 - inlier_ratio ** sample_size))``, clipped to
    ``[1, cap]`` (Fischler & Bolles 1981; Hartley & Zisserman, eq. 4.18).

    Args:
        inlier_ratio: fraction of inliers among the usable points of the best hypothesis so far,
            in [0, 1].
        sample_size: points in a minimal sample (3 for P3P and for a rigid fit).
        confidence: stopping confidence, in (0, 1).
        cap: the most hypotheses the caller allows (returned when no inlier is known yet).
    """
    if inlier_ratio >= 1.0:
        return 1
    if inlier_ratio <= 0.0:
        return cap
    p_good = inlier_ratio**sample_size
    if p_good <= 1e-12:
        return cap
    return min(cap, max(1, math.ceil(math.log(1.0 - confidence) / math.log1p(-p_good))))
