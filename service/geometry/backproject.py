"""Depth back-projection into camera-frame points, and deterministic point sampling.

Depth follows the BOP convention: ``depth * depth_scale_mm`` is the distance along the camera's z
axis in millimetres (0, NaN or negative: no measurement). Points come back in **metres**, camera
frame (OpenCV: x right, y down, z forward), because that is what the RGB-D networks take
(docs/model-contracts.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.errors import DegenerateInput, DepthError, ShapeError
from service.geometry._guards import as_intrinsics, as_mask
from service.geometry._jit import kernel

__all__ = [
    "backproject_depth",
    "backproject_depth_with_pixels",
    "box_pixel_window",
    "sample_indices",
    "sample_points",
    "warm_up",
]


def box_pixel_window(
    shape: tuple[int, int], box_xyxy: Sequence[float] | ArrayLike | None
) -> tuple[int, int, int, int]:
    """The integer pixel window ``(x0, y0, x1, y1)`` (ends exclusive) of a box, clipped."""
    h, w = shape
    if box_xyxy is None:
        return 0, 0, w, h
    b = np.asarray(box_xyxy, dtype=np.float64).reshape(-1)
    if b.shape != (4,) or not np.all(np.isfinite(b)):
        raise ShapeError(
            "box_xyxy must be 4 finite numbers (x1, y1, x2, y2), pixels", field="box_xyxy"
        )
    x0 = int(np.clip(np.floor(b[0]), 0, w))
    y0 = int(np.clip(np.floor(b[1]), 0, h))
    x1 = int(np.clip(np.ceil(b[2]), 0, w))
    y1 = int(np.clip(np.ceil(b[3]), 0, h))
    return x0, y0, max(x0, x1), max(y0, y1)


def backproject_depth_with_pixels(
    depth: ArrayLike,
    K: ArrayLike,
    depth_scale_mm: float,
    *,
    box_xyxy: Sequence[float] | ArrayLike | None = None,
    mask: ArrayLike | None = None,
) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
    """Back-project valid depth pixels and return them with their pixel coordinates.

    Args:
        depth: (H, W) uint16 or float32/float64 depth; ``depth * depth_scale_mm`` = mm along z.
        K: (3, 3) pinhole intrinsics of the depth image, pixels.
        depth_scale_mm: millimetres per depth unit (BOP ``depth_scale``; 1.0 for depth in mm).
        box_xyxy: optional ``(x1, y1, x2, y2)`` box in pixels, clipped to the image; only pixels
            inside it are used.
        mask: optional (H, W) bool mask (full image size); only True pixels are used (a numeric
            mask is taken as ``mask > 0.5``).

    Returns:
        ``(pts_cam_m, uv_px)``: (N, 3) float32 camera-frame points in metres, and (N, 2) int32
        pixel coordinates ``(u, v)`` (column, row) of each point, row-major order.

    Raises:
        DepthError: depth of the wrong rank or dtype, a non-positive depth scale, or a mask of the
            wrong shape.
    """
    pts, uv = _backproject(depth, K, depth_scale_mm, box_xyxy, mask, with_pixels=True)
    return pts, cast("NDArray[np.int32]", uv)


def _backproject(
    depth: ArrayLike,
    K: ArrayLike,
    depth_scale_mm: float,
    box_xyxy: Sequence[float] | ArrayLike | None,
    mask: ArrayLike | None,
    *,
    with_pixels: bool,
) -> tuple[NDArray[np.float32], NDArray[np.int32] | None]:
    """Shared body of the two public functions; skips the pixel coordinates when not wanted."""
    d = np.asarray(depth)
    if d.ndim != 2:
        raise DepthError(f"depth must be (H, W), got shape {d.shape}", field="depth")
    if d.dtype not in (np.uint16, np.float32, np.float64):
        raise DepthError(f"depth must be uint16 or float32, got {d.dtype}", field="depth")
    if not (np.isfinite(depth_scale_mm) and depth_scale_mm > 0):
        raise DepthError("depth_scale_mm must be a positive number", field="depth_scale_mm")
    Km = as_intrinsics(K)
    x0, y0, x1, y1 = box_pixel_window(d.shape, box_xyxy)
    win = d[y0:y1, x0:x1]
    scale_m = np.float32(depth_scale_mm / 1000.0)
    with np.errstate(invalid="ignore"):
        valid = win > 0  # NaN compares False
    if mask is not None:
        mk = np.asarray(mask)
        if mk.shape != d.shape:
            raise DepthError(
                f"mask must have the depth's shape {d.shape}, got {mk.shape}", field="mask"
            )
        valid &= as_mask(mk[y0:y1, x0:x1])
    fx, skew, cx = (float(x) for x in Km[0])
    fy, cy = float(Km[1, 1]), float(Km[1, 2])
    # normalised image coordinates of each column / row; skew is folded into x
    y_row = (np.arange(y0, y1, dtype=np.float32) - np.float32(cy)) * np.float32(1.0 / fy)
    x_col = (np.arange(x0, x1, dtype=np.float32) - np.float32(cx)) * np.float32(1.0 / fx)
    count = int(np.count_nonzero(valid))
    pts = np.empty((count, 3), dtype=np.float32)
    uv = np.empty((count if with_pixels else 0, 2), dtype=np.int32)
    _fill(d, y0, x0, valid, x_col, y_row, scale_m, np.float32(skew / fx), pts, uv)
    return pts, (uv if with_pixels else None)


@kernel
def _fill(
    depth: NDArray[np.generic],
    y0: int,
    x0: int,
    valid: NDArray[np.bool_],
    x_col: NDArray[np.float32],
    y_row: NDArray[np.float32],
    scale_m: np.float32,
    shear: np.float32,
    pts: NDArray[np.float32],
    uv: NDArray[np.int32],
) -> None:
    """Write the points of the ``valid`` (h, w) pixels of the window at ``(y0, x0)`` of
    ``depth`` into ``pts`` (and their pixels into ``uv`` unless it has no rows), row-major, in
    float32 with the formula's operations in numpy's order (the same bits as the array
    expression ``z * (x_col - shear * y_row)``)."""
    k = 0
    pixels = uv.shape[0] > 0
    for r in range(valid.shape[0]):
        yn = y_row[r]
        xs = shear * yn
        for c in range(valid.shape[1]):
            if valid[r, c]:
                z = np.float32(depth[y0 + r, x0 + c]) * scale_m
                pts[k, 0] = z * (x_col[c] - xs)
                pts[k, 1] = z * yn
                pts[k, 2] = z
                if pixels:
                    uv[k, 0] = x0 + c
                    uv[k, 1] = y0 + r
                k += 1


def backproject_depth(
    depth: ArrayLike,
    K: ArrayLike,
    depth_scale_mm: float,
    *,
    box_xyxy: Sequence[float] | ArrayLike | None = None,
    mask: ArrayLike | None = None,
) -> NDArray[np.float32]:
    """Camera-frame points (N, 3) float32, **metres**, of the valid depth pixels.

    See :func:`backproject_depth_with_pixels` for the arguments; this drops the pixel coordinates.
    """
    return _backproject(depth, K, depth_scale_mm, box_xyxy, mask, with_pixels=False)[0]


def sample_indices(n_pts: int, n: int, *, seed: int = 0) -> NDArray[np.intp]:
    """Deterministically choose exactly ``n`` of ``n_pts`` rows: the indices that
    :func:`sample_points` takes, for sampling other per-point arrays (pixels) alike.

    Without replacement when ``n_pts >= n``; otherwise every row once plus ``n - n_pts`` repeats
    drawn uniformly. Sorted, so rows keep their input order within the sample.

    Args:
        n_pts: number of rows to choose from.
        n: number of indices wanted, >= 1.
        seed: seed of ``np.random.default_rng``.

    Returns:
        (n,) sorted indices into ``0 .. n_pts - 1``.

    Raises:
        ShapeError: ``n < 1``.
        DegenerateInput: ``n_pts == 0`` (nothing to sample from, e.g. no valid depth in the box).
    """
    if int(n) < 1:
        raise ShapeError(f"n must be >= 1, got {n}", field="n")
    n = int(n)
    if n_pts == 0:
        raise DegenerateInput("no points to sample from (no valid depth?)", field="pts")
    rng = np.random.default_rng(seed)
    if n_pts >= n:
        return np.sort(rng.choice(n_pts, size=n, replace=False))
    return np.sort(np.concatenate([np.arange(n_pts), rng.integers(0, n_pts, size=n - n_pts)]))


def sample_points(pts: ArrayLike, n: int, *, seed: int = 0) -> NDArray[np.floating]:
    """Deterministically sample exactly ``n`` rows of ``pts`` (any frame and unit, dtype kept).

    The rows :func:`sample_indices` chooses: without replacement when ``N >= n``; otherwise every
    point once plus ``n - N`` repeats drawn uniformly. Rows keep their input order within the
    sample (sorted indices), so equal inputs and seeds give equal outputs.

    Args:
        pts: (N, 3) points.
        n: number of rows wanted, >= 1.
        seed: seed of ``np.random.default_rng``.

    Returns:
        (n, 3) array of the same dtype as ``pts``.

    Raises:
        ShapeError: ``pts`` not (N, 3) or ``n < 1``.
        DegenerateInput: ``N == 0`` (nothing to sample from, e.g. no valid depth in the box).
    """
    arr = np.asarray(pts)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ShapeError(f"pts must have shape (N, 3), got {arr.shape}", field="pts")
    return arr[sample_indices(arr.shape[0], n, seed=seed)]


def warm_up() -> None:
    """Compile (or load from numba's cache) the back-projection of each depth dtype, writable
    and read-only (a request's decoded depth is read-only: numba compiles each apart)."""
    K = np.array([[500.0, 0.0, 4.0], [0.0, 500.0, 4.0], [0.0, 0.0, 1.0]])
    for dtype in (np.uint16, np.float32, np.float64):
        depth = np.ones((8, 8), dtype=dtype)
        backproject_depth_with_pixels(depth, K, 1.0)
        depth.setflags(write=False)
        backproject_depth_with_pixels(depth, K, 1.0)
