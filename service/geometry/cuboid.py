"""Category-level cuboids: a box of unknown shape from its 9 projected keypoints, and its scale.

A category-level model (MediaPipe Objectron) predicts where the 8 corners and the centre of an
object's box project, for objects it has never seen: the box's proportions are unknown, and from
one RGB image its size is known only up to one factor (a box twice as large, twice as far,
projects the same). :func:`fit_cuboid` finds the rotation, translation and proportions with one
side fixed to a given length; :func:`scale_from_depth` finds the factor from a depth image.

Keypoint order (the store's, see docs/model-contracts.md): the 8 corners with x slowest,
``(-,-,-), (-,-,+), (-,+,-), (-,+,+), (+,-,-), ...``, then the centre. The box frame has its
origin at the centre and its axes along the box sides. Pixels: ``u`` = column, ``v`` = row.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from service.errors import DegenerateInput, SolverFailed
from service.geometry._guards import as_intrinsics, as_points, as_vector

__all__ = ["CuboidFit", "box_signs", "fit_cuboid", "scale_from_depth"]

# a proportion differing from the default by a factor e (log e = 1) costs this many pixels: a
# weak pull that only settles what the keypoints leave undetermined (a box seen face-on)
_SHAPE_PRIOR_PX = 1.0
_MIN_SIDE = 1e-3  # of the fixed side: flatter boxes are degenerate


# a start of the refinement: rotation (3, 3), translation (3,), side lengths (3,)
_Start = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


def box_signs() -> NDArray[np.float64]:
    """(9, 3): corner ``i`` is ``centre + signs[i] * size / 2``; the last row (centre) is 0."""
    corners = [[(i >> 2) & 1, (i >> 1) & 1, i & 1] for i in range(8)]
    return np.vstack([np.asarray(corners, np.float64) * 2.0 - 1.0, np.zeros((1, 3))])


@dataclass(frozen=True)
class CuboidFit:
    """A box in the camera frame: ``x_cam = R_cam_from_box @ x_box + t_cam_from_box_mm``.

    Attributes:
        R_cam_from_box: (3, 3) float64 rotation.
        t_cam_from_box_mm: (3,) float64, the box centre in the camera frame, mm.
        size_mm: (3,) float64 side lengths along the box's x, y, z, mm.
        reprojection_error_px: RMS distance of the 9 reprojected keypoints to the given ones.
    """

    R_cam_from_box: NDArray[np.float64]
    t_cam_from_box_mm: NDArray[np.float64]
    size_mm: NDArray[np.float64]
    reprojection_error_px: float

    def scaled(self, factor: float) -> CuboidFit:
        """The same projection with the box ``factor`` times larger and farther."""
        return CuboidFit(
            self.R_cam_from_box,
            self.t_cam_from_box_mm * factor,
            self.size_mm * factor,
            self.reprojection_error_px,
        )


def _project(
    R: NDArray[np.float64],
    t: NDArray[np.float64],
    size: NDArray[np.float64],
    K: NDArray[np.float64],
) -> NDArray[np.float64]:
    pts = (box_signs() * size / 2.0) @ R.T + t
    z = pts[:, 2:3]
    if np.any(z <= 1e-9):
        return np.full((9, 2), 1e9)
    uvw = pts @ K.T
    return uvw[:, :2] / uvw[:, 2:3]


def _nearest_rotation(M: NDArray[np.float64]) -> NDArray[np.float64]:
    U, _, Vt = np.linalg.svd(M)
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt))) or 1.0])
    return U @ D @ Vt


def _linear_init(uv: NDArray[np.float64], K: NDArray[np.float64]) -> _Start | None:
    """EPnP for a parallelepiped of unknown shape: centre and half-side vectors in the camera
    frame from the 18 linear projection equations (MediaPipe's Objectron lifts its boxes so)."""
    xy = np.c_[uv, np.ones(9)] @ np.linalg.inv(K).T
    signs = box_signs()
    M = np.zeros((18, 12))
    for i in range(9):
        A = np.hstack([np.eye(3), *(signs[i, k] * np.eye(3) for k in range(3))])  # 3 x 12
        M[2 * i] = A[0] - xy[i, 0] * A[2]
        M[2 * i + 1] = A[1] - xy[i, 1] * A[2]
    theta = np.linalg.svd(M)[2][-1]
    c0, halves = theta[:3], theta[3:].reshape(3, 3)  # rows: half-side vectors
    if c0[2] < 0:
        c0, halves = -c0, -halves
    lengths = np.linalg.norm(halves, axis=1)
    if c0[2] <= 0 or np.any(lengths <= 1e-9 * max(float(np.linalg.norm(c0)), 1e-12)):
        return None
    R = _nearest_rotation((halves / lengths[:, None]).T)
    return R, np.asarray(c0, np.float64), np.asarray(2.0 * lengths, np.float64)


def _pnp_init(
    uv: NDArray[np.float64], K: NDArray[np.float64], size: NDArray[np.float64]
) -> _Start | None:
    """OpenCV's PnP on the box of the given proportions (a second start for the refinement)."""
    ok, rvec, tvec = cv2.solvePnP(box_signs() * size / 2.0, uv, K, None, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        return None
    R = np.asarray(cv2.Rodrigues(rvec)[0], np.float64)
    return R, np.asarray(tvec, np.float64).reshape(3), size.copy()


def _refine(
    uv: NDArray[np.float64],
    K: NDArray[np.float64],
    start: _Start,
    prior_mm: NDArray[np.float64],
    axis: int,
) -> CuboidFit:
    """Levenberg-Marquardt on rotation vector, translation and the two free log side lengths;
    side ``axis`` stays ``prior_mm[axis]``."""
    R0, t0, size0 = start
    g = prior_mm[axis] / size0[axis]  # move the start to the fixed side's length
    free = [k for k in range(3) if k != axis]
    log_prior = np.log(prior_mm[free] / prior_mm[axis])

    def unpack(p: NDArray[np.float64]) -> _Start:
        size = np.empty(3)
        size[axis] = prior_mm[axis]
        size[free] = prior_mm[axis] * np.exp(p[6:8])
        return np.asarray(cv2.Rodrigues(p[:3])[0], np.float64), np.asarray(p[3:6]), size

    def residuals(p: NDArray[np.float64]) -> NDArray[np.float64]:
        err = (_project(*unpack(p), K) - uv).reshape(-1)
        return np.concatenate([err, _SHAPE_PRIOR_PX * (p[6:8] - log_prior)])

    ratio = np.maximum(size0[free] / size0[axis], _MIN_SIDE)
    p0 = np.concatenate([cv2.Rodrigues(R0)[0].reshape(3), t0 * g, np.log(ratio)])
    res = least_squares(residuals, p0, method="lm", max_nfev=400, x_scale="jac")
    R, t, size = unpack(res.x)
    rms = float(np.sqrt(np.mean(np.sum((_project(R, t, size, K) - uv) ** 2, axis=1))))
    return CuboidFit(R, np.asarray(t, np.float64), size, rms)


def fit_cuboid(
    uv_px: ArrayLike, K: ArrayLike, prior_size_mm: ArrayLike, *, fixed_axis: int
) -> CuboidFit:
    """The box whose 9 keypoints project onto ``uv_px``, with side ``fixed_axis`` as long as
    ``prior_size_mm[fixed_axis]``.

    Two starts are refined (EPnP for a parallelepiped of unknown shape, and PnP on the prior's
    proportions) and the one that reprojects better is kept; the proportions are pulled weakly
    towards the prior's where the keypoints leave them undetermined.

    Args:
        uv_px: (9, 2) pixels, the store's keypoint order (8 corners x slowest, then the centre).
        K: (3, 3) pinhole intrinsics, pixels.
        prior_size_mm: (3,) the category's typical side lengths along x, y, z, mm (> 0).
        fixed_axis: 0, 1 or 2: the side whose length is taken as known.

    Returns:
        The fit; its translation and sizes are right for the fixed side's length, and scale
        together for any other (:meth:`CuboidFit.scaled`).
    """
    uv = as_points(uv_px, 2, "uv_px")
    if uv.shape[0] != 9:
        raise DegenerateInput(f"a cuboid has 9 keypoints, got {uv.shape[0]}", field="uv_px")
    Kc = as_intrinsics(K)
    prior = as_vector(prior_size_mm, 3, "prior_size_mm")
    if np.any(prior <= 0):
        raise DegenerateInput("prior_size_mm must be positive", field="prior_size_mm")
    if fixed_axis not in (0, 1, 2):
        raise DegenerateInput(f"fixed_axis must be 0, 1 or 2, got {fixed_axis}", field="axis")
    if float(np.ptp(uv[:8], axis=0).min()) < 1e-6:
        raise DegenerateInput("the keypoints are collinear", field="uv_px")
    starts = [s for s in (_linear_init(uv, Kc), _pnp_init(uv, Kc, prior)) if s is not None]
    fits = [_refine(uv, Kc, s, prior, fixed_axis) for s in starts]
    fits = [
        f for f in fits if np.all(np.isfinite(f.t_cam_from_box_mm)) and f.t_cam_from_box_mm[2] > 0
    ]
    if not fits:
        raise SolverFailed("no cuboid in front of the camera fits the keypoints")
    return min(fits, key=lambda f: f.reprojection_error_px)


def _ray_box_depths(
    uv: NDArray[np.float64], K: NDArray[np.float64], fit: CuboidFit
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Depth (camera z) where each pixel's ray enters and leaves the box; NaN where it misses."""
    rays = np.c_[uv, np.ones(len(uv))] @ np.linalg.inv(K).T  # z = 1: the ray parameter is depth
    R, t, half = fit.R_cam_from_box, fit.t_cam_from_box_mm, fit.size_mm / 2.0
    origin = -R.T @ t  # the camera centre in the box frame
    d = rays @ R  # ray directions in the box frame
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - origin) / d
        t2 = (half - origin) / d
    near = np.nanmax(np.minimum(t1, t2), axis=1)
    far = np.nanmin(np.maximum(t1, t2), axis=1)
    miss = ~(far > np.maximum(near, 0.0))
    near[miss] = np.nan
    far[miss] = np.nan
    return near, far


def scale_from_depth(
    fit: CuboidFit,
    depth_mm: ArrayLike,
    K: ArrayLike,
    *,
    max_pixels: int = 4000,
    tolerance: float = 0.01,
) -> tuple[float, int]:
    """The factor by which to scale ``fit`` (about the camera centre) so that its box holds the
    most depth points, and how many it then holds.

    Every valid depth pixel inside the box's projection gives the interval of factors for which
    its point lies in the box (between where its ray enters and leaves it, widened by
    ``tolerance``); the answer is the middle of the factors covered by the most intervals.

    Args:
        fit: a box at any scale.
        depth_mm: (H, W) float depth, mm; 0 or non-finite = no measurement.
        K: (3, 3) pinhole intrinsics of the depth image, pixels.
        max_pixels: at most this many pixels of the box's projection are used (a regular grid).
        tolerance: relative slack of each interval (0.01: 1% of the depth).

    Returns:
        ``(factor, points)``; DegenerateInput when under 10 pixels have depth.
    """
    depth = np.asarray(depth_mm, dtype=np.float64)
    if depth.ndim != 2:
        raise DegenerateInput(f"depth_mm must be (H, W), got {depth.shape}", field="depth")
    Kc = as_intrinsics(K)
    h, w = depth.shape
    corners = _project(fit.R_cam_from_box, fit.t_cam_from_box_mm, fit.size_mm, Kc)
    x0, y0 = np.clip(np.floor(corners.min(axis=0)), 0, [w - 1, h - 1]).astype(int)
    x1, y1 = np.clip(np.ceil(corners.max(axis=0)), 0, [w - 1, h - 1]).astype(int)
    area = max((x1 - x0 + 1) * (y1 - y0 + 1), 1)
    step = max(1, int(np.ceil(np.sqrt(area / max_pixels))))
    vv, uu = np.mgrid[y0 : y1 + 1 : step, x0 : x1 + 1 : step]
    u, v = uu.reshape(-1), vv.reshape(-1)
    z = depth[v, u]
    near, far = _ray_box_depths(np.c_[u, v].astype(np.float64), Kc, fit)
    ok = np.isfinite(z) & (z > 0) & np.isfinite(near)
    if int(ok.sum()) < 10:
        raise DegenerateInput(f"only {int(ok.sum())} pixels of the box have depth", field="depth")
    # point j is in the box scaled by f when near_j * f <= z_j <= far_j * f
    lo = z[ok] / far[ok] * (1.0 - tolerance)
    hi = z[ok] / near[ok] * (1.0 + tolerance)
    ends = np.concatenate([lo, hi])
    step_in = np.concatenate([np.ones(len(lo)), -np.ones(len(hi))])
    order = np.lexsort((-step_in, ends))  # at equal values, enter before leaving
    cover = np.cumsum(step_in[order])
    best = int(cover.max())
    at = np.flatnonzero(cover == best)
    # the widest run of maximal cover: from an entry reaching it to the next end
    sorted_ends = ends[order]
    start, stop = sorted_ends[at], sorted_ends[np.minimum(at + 1, len(order) - 1)]
    i = int(np.argmax(stop - start))
    return float((start[i] + stop[i]) / 2.0), best
