"""Intersection over union of two oriented 3D boxes (NOCS's 3D IoU at 50% / 75%).

A box is its pose and size: ``x_cam = R (x_box) + centre`` for ``x_box`` in
``[-size/2, size/2]`` per axis, all in mm. Pure numpy, no I/O.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.errors import ShapeError
from service.geometry._guards import as_matrix, as_vector

__all__ = ["box_iou_3d"]


# a box as (rotation, centre, half side lengths)
_Box = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


def _inside_share(a: _Box, b: _Box, n: int) -> float:
    """Share of a regular n^3 grid of cell midpoints of box a that lies inside box b."""
    (R_a, c_a, half_a), (R_b, c_b, half_b) = a, b
    g = (np.arange(n) + 0.5) / n * 2.0 - 1.0
    grid = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3) * half_a
    in_b = ((grid @ R_a.T + c_a) - c_b) @ R_b  # box-b coordinates, row-wise R_b^T (x - c_b)
    return float(np.mean(np.all(np.abs(in_b) <= half_b, axis=1)))


def box_iou_3d(
    R_a: ArrayLike,
    centre_a_mm: ArrayLike,
    size_a_mm: ArrayLike,
    R_b: ArrayLike,
    centre_b_mm: ArrayLike,
    size_b_mm: ArrayLike,
    *,
    samples_per_axis: int = 32,
) -> float:
    """IoU in 0..1 of boxes a and b (rotation (3, 3), centre (3,) mm, side lengths (3,) mm).

    The intersection volume is measured on a regular grid of ``samples_per_axis`` ^ 3 cell
    midpoints in each box (the mean of the two estimates): exact for boxes that overlap by
    whole grid cells, within about ``1 / samples_per_axis`` otherwise.
    """
    Ra, Rb = as_matrix(R_a, (3, 3), "R_a"), as_matrix(R_b, (3, 3), "R_b")
    ca, cb = as_vector(centre_a_mm, 3, "centre_a_mm"), as_vector(centre_b_mm, 3, "centre_b_mm")
    sa, sb = as_vector(size_a_mm, 3, "size_a_mm"), as_vector(size_b_mm, 3, "size_b_mm")
    if not (np.all(sa > 0) and np.all(sb > 0)) or samples_per_axis < 2:
        raise ShapeError("box sizes must be > 0 and samples_per_axis >= 2", field="size_mm")
    va, vb = float(np.prod(sa)), float(np.prod(sb))
    n = int(samples_per_axis)
    a, b = (Ra, ca, sa / 2), (Rb, cb, sb / 2)
    inter = 0.5 * (_inside_share(a, b, n) * va + _inside_share(b, a, n) * vb)
    return float(inter / (va + vb - inter))
