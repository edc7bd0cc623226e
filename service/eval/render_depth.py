"""CPU depth rendering of a triangle mesh (a vectorised numpy z-buffer), for VSD.

Conventions: OpenCV pinhole camera, ``x_cam = R x_obj + t`` with t in mm, pixel (u, v) has its
centre at integer coordinates (``u = fx x / z + cx``), depth is the camera-frame z in mm
(float32, 0 = no surface). A pixel is covered by a triangle when its centre lies inside the
triangle's projection (edges included); its depth is interpolated perspective-correctly (1/z is
linear in screen space, so a plane renders its exact depth), and the nearest surface wins. No
back-face culling (the z-test handles closed meshes) and no near-plane clipping: triangles with
a vertex closer than ``z_near_mm`` are dropped.

The work is split into chunks of at most ``_MAX_CANDIDATES`` (triangle, pixel) pairs of the
triangles' bounding boxes, so one large triangle costs memory proportional to its pixel area.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.errors import ShapeError
from service.geometry._guards import as_intrinsics, as_matrix, as_points, as_vector

__all__ = ["render_depth"]

_MAX_CANDIDATES = 2_000_000


def _rasterise_chunk(
    zbuf: NDArray[np.float64],
    origin: tuple[int, int],
    uv: NDArray[np.float64],
    z: NDArray[np.float64],
    boxes: NDArray[np.int64],
) -> None:
    """Draw the triangles ``uv`` (M, 3, 2) px, vertex depths ``z`` (M, 3) mm, into ``zbuf``.

    ``boxes`` (M, 4): each triangle's pixel box as ``(x0, y0, nx, ny)``, its first column and
    row and its width and height in pixels.
    """
    x0, y0, nx, ny = boxes.T
    counts = nx * ny
    total = int(counts.sum())
    if total == 0:
        return
    tri = np.repeat(np.arange(len(counts)), counts)
    starts = np.cumsum(counts) - counts
    k = np.arange(total) - starts[tri]
    px = (x0[tri] + k % nx[tri]).astype(np.float64)
    py = (y0[tri] + k // nx[tri]).astype(np.float64)
    a, b, c = uv[tri, 0], uv[tri, 1], uv[tri, 2]  # (M, 2) each
    denom = (b[:, 1] - c[:, 1]) * (a[:, 0] - c[:, 0]) + (c[:, 0] - b[:, 0]) * (a[:, 1] - c[:, 1])
    l0 = ((b[:, 1] - c[:, 1]) * (px - c[:, 0]) + (c[:, 0] - b[:, 0]) * (py - c[:, 1])) / denom
    l1 = ((c[:, 1] - a[:, 1]) * (px - c[:, 0]) + (a[:, 0] - c[:, 0]) * (py - c[:, 1])) / denom
    l2 = 1.0 - l0 - l1
    eps = -1e-9
    inside = (l0 >= eps) & (l1 >= eps) & (l2 >= eps)
    if not np.any(inside):
        return
    zt = z[tri[inside]]
    inv_z = l0[inside] / zt[:, 0] + l1[inside] / zt[:, 1] + l2[inside] / zt[:, 2]
    depth = 1.0 / inv_z
    # zbuf is the window of the image starting at pixel origin = (x, y).
    w = zbuf.shape[1]
    flat = (py[inside].astype(np.int64) - origin[1]) * w + px[inside].astype(np.int64) - origin[0]
    np.minimum.at(zbuf.reshape(-1), flat, depth)


def render_depth(
    vertices_mm: ArrayLike,
    faces: ArrayLike,
    K: ArrayLike,
    R_cam_from_obj: ArrayLike,
    t_cam_from_obj_mm: ArrayLike,
    width: int,
    height: int,
    *,
    z_near_mm: float = 1.0,
) -> NDArray[np.float32]:
    """Depth map of a mesh in one pose.

    Args:
        vertices_mm: (N, 3) float, object frame, mm.
        faces: (F, 3) int vertex indices.
        K: (3, 3) intrinsics, px.
        R_cam_from_obj: (3, 3); t_cam_from_obj_mm: (3,) mm.
        width, height: image size, px.
        z_near_mm: triangles with any vertex nearer than this are not drawn.

    Returns:
        (height, width) float32 depth in mm, 0 where no triangle covers the pixel centre.
    """
    V = as_points(vertices_mm, 3, "vertices_mm")
    F = np.asarray(faces)
    if F.ndim != 2 or F.shape[1] != 3 or (F.size and not np.issubdtype(F.dtype, np.integer)):
        raise ShapeError(f"faces must be an (F, 3) integer array, got {F.shape}", field="faces")
    if F.size and (F.min() < 0 or F.max() >= len(V)):
        raise ShapeError("faces index outside vertices_mm", field="faces")
    if width <= 0 or height <= 0:
        raise ShapeError("width and height must be positive", field="width")
    Kp = as_intrinsics(K)
    R = as_matrix(R_cam_from_obj, (3, 3), "R_cam_from_obj")
    t = as_vector(t_cam_from_obj_mm, 3, "t_cam_from_obj_mm")
    out = np.zeros((height, width), np.float32)
    if F.size == 0:
        return out

    cam = V @ R.T + t
    z_tri = cam[F, 2]  # (F, 3)
    keep = np.all(z_tri >= z_near_mm, axis=1)
    F, z_tri = F[keep], z_tri[keep]
    uvw = cam @ Kp.T
    uv_all = uvw[:, :2] / np.maximum(uvw[:, 2:3], 1e-12)
    uv = uv_all[F]  # (F, 3, 2)
    x0 = np.maximum(np.ceil(uv[:, :, 0].min(axis=1)), 0)
    x1 = np.minimum(np.floor(uv[:, :, 0].max(axis=1)), width - 1)
    y0 = np.maximum(np.ceil(uv[:, :, 1].min(axis=1)), 0)
    y1 = np.minimum(np.floor(uv[:, :, 1].max(axis=1)), height - 1)
    e1, e2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    area2 = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    ok = (x1 >= x0) & (y1 >= y0) & (np.abs(area2) > 1e-12)
    uv, z_tri = uv[ok], z_tri[ok]
    x0i, y0i = x0[ok].astype(np.int64), y0[ok].astype(np.int64)
    nx = x1[ok].astype(np.int64) - x0i + 1
    ny = y1[ok].astype(np.int64) - y0i + 1
    boxes = np.stack([x0i, y0i, nx, ny], axis=1)
    counts = nx * ny
    if len(counts) == 0:
        return out
    # The z-buffer covers only the window the visible triangles' boxes span.
    ox, oy = int(x0i.min()), int(y0i.min())
    zbuf = np.full((int((y0i + ny).max()) - oy, int((x0i + nx).max()) - ox), np.inf)
    # Chunk boundaries so that each chunk holds at most _MAX_CANDIDATES candidate pixels
    # (a single triangle larger than that is a chunk of its own).
    csum = np.cumsum(counts)
    start = 0
    while start < len(counts):
        base = csum[start - 1] if start else 0
        end = int(np.searchsorted(csum, base + _MAX_CANDIDATES, side="right"))
        end = max(end, start + 1)
        sl = slice(start, end)
        _rasterise_chunk(zbuf, (ox, oy), uv[sl], z_tri[sl], boxes[sl])
        start = end
    zbuf[np.isinf(zbuf)] = 0.0
    out[oy : oy + zbuf.shape[0], ox : ox + zbuf.shape[1]] = zbuf
    return out
