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

_BAND_PIXELS = 8192  # pixels per band of rows: (band, W, 3) float32 buffers of ~100 KB
_POINT = np.dtype((np.void, 12))  # one point's 3 float32 as a single item
_PIXEL = np.dtype((np.void, 8))  # one pixel's 2 int32 as a single item

__all__ = [
    "backproject_depth",
    "backproject_depth_with_pixels",
    "box_pixel_window",
    "sample_indices",
    "sample_points",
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
    h, w = win.shape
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
    pts = np.empty((int(np.count_nonzero(valid)), 3), dtype=np.float32)
    uv = np.empty((pts.shape[0], 2), dtype=np.int32) if with_pixels else None
    # Bands of rows: fill a small dense (rows, w, 3) buffer, reused across bands, and copy its
    # valid entries straight into the output. Far faster in numpy than np.nonzero plus
    # per-coordinate gathers, and the buffers stay in cache instead of being fresh,
    # page-faulting image-sized temporaries. Each point is copied as one 12-byte item (a void
    # view of its 3 floats): boolean indexing of items is faster than np.compress of rows.
    band = max(1, min(h, _BAND_PIXELS // max(w, 1)))
    dense = np.empty((band, w, 3), dtype=np.float32)
    dense_items = dense.reshape(-1, 3).view(_POINT).reshape(-1)
    pts_items = pts.view(_POINT).reshape(-1)
    grid = np.empty((band, w, 2), dtype=np.int32) if with_pixels else None
    if grid is not None and uv is not None:
        grid[..., 0] = np.arange(x0, x1, dtype=np.int32)[None, :]
        grid_items = grid.reshape(-1, 2).view(_PIXEL).reshape(-1)
        uv_items = uv.view(_PIXEL).reshape(-1)
    pos = 0
    for r0 in range(0, h, band):
        r1 = min(h, r0 + band)
        rows = r1 - r0
        keep = valid[r0:r1].reshape(-1)
        n_band = int(np.count_nonzero(keep))
        if n_band == 0:
            continue
        buf = dense[:rows]
        np.multiply(win[r0:r1], scale_m, out=buf[..., 2], dtype=np.float32, casting="unsafe")
        x_n = x_col[None, :]
        if skew != 0.0:
            x_n = x_n - np.float32(skew / fx) * y_row[r0:r1, None]
        np.multiply(buf[..., 2], x_n, out=buf[..., 0])
        np.multiply(buf[..., 2], y_row[r0:r1, None], out=buf[..., 1])
        pts_items[pos : pos + n_band] = dense_items[: rows * w][keep]
        if uv is not None and grid is not None:
            gbuf = grid[:rows]
            gbuf[..., 1] = np.arange(y0 + r0, y0 + r1, dtype=np.int32)[:, None]
            uv_items[pos : pos + n_band] = grid_items[: rows * w][keep]
        pos += n_band
    return pts, uv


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
