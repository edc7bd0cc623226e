"""PVNet RANSAC voting: keypoint locations and their uncertainty from a unit-vector field.

Coordinates are ``(x, y)`` pixel coordinates of the map (``x`` = column, ``y`` = row), in the map's
own pixels (crop pixels for the ``vectorfield`` models; the caller maps them to image pixels).
The vector field holds, for every pixel and keypoint ``k``, a unit vector ``(vectors[2k],
vectors[2k + 1])`` = ``(dx, dy)`` pointing from the pixel towards the keypoint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.errors import DegenerateInput, ShapeError
from service.geometry._guards import as_mask
from service.geometry._jit import kernel

__all__ = ["VotingResult", "vote_keypoints", "warm_up"]

# Hypotheses farther than this many map sizes from the map centre come from near-parallel pixel
# pairs: they are dropped (a box keypoint is never that far out of its crop).
_MAX_DISTANCE_FACTOR = 4.0
_PARALLEL_EPS = 1e-3  # |sin| of the angle between the two lines below this: no intersection


@dataclass(frozen=True)
class VotingResult:
    """Voted keypoints, map pixel coordinates ``(x, y)``.

    Attributes:
        means_px: (K, 2) float64 keypoint estimates: the least-squares intersection of the lines
            of the pixels voting for the best hypothesis (the best hypothesis itself when those
            lines are near parallel).
        covariances_px2: (K, 2, 2) float64 vote-weighted covariance of all hypotheses about the
            mean, px^2 (PVNet's uncertainty for :func:`solve_pnp_uncertainty`).
        votes: (K,) int64 number of pixels voting for the best hypothesis.
        inlier_fraction: (K,) float64 ``votes`` / number of pixels used.
    """

    means_px: NDArray[np.float64]
    covariances_px2: NDArray[np.float64]
    votes: NDArray[np.int64]
    inlier_fraction: NDArray[np.float64]


def vote_keypoints(
    mask: ArrayLike,
    vectors: ArrayLike,
    *,
    hypotheses: int = 128,
    cosine_threshold: float = 0.99,
    seed: int = 0,
    max_pixels: int | None = None,
    min_pixels: int = 5,
) -> VotingResult:
    """RANSAC voting over the mask pixels for every keypoint at once.

    For each keypoint, ``hypotheses`` random pixel pairs give candidate points (the intersection
    of the two pixels' lines); a pixel votes for a candidate when the cosine between its vector and
    the direction from it to the candidate exceeds ``cosine_threshold``. Votes are counted for all
    keypoints, candidates and pixels in one compiled pass (:func:`_count_votes`): with
    ``d = h - p`` the test ``v.d > c |d|`` is ``v.d > 0 and (v.d)^2 > c^2 |d|^2``.

    Args:
        mask: (H, W) bool object mask of the map (a numeric mask, 0/1 or probabilities, is
            taken as ``mask > 0.5``).
        vectors: (2K, H, W) float vector field, ``(dx, dy)`` interleaved per keypoint; vectors are
            normalised here, zero or non-finite ones never vote.
        hypotheses: candidates per keypoint.
        cosine_threshold: vote threshold on the cosine, in (0, 1).
        seed: seed of ``np.random.default_rng`` (pair sampling and pixel subsampling).
        max_pixels: if set, at most this many mask pixels (a deterministic random subset) vote.
        min_pixels: fewest mask pixels accepted.

    Returns:
        :class:`VotingResult` in map pixels ``(x, y)``.

    Raises:
        ShapeError: wrong shapes or parameters.
        DegenerateInput: fewer than ``min_pixels`` mask pixels, or no keypoint line pair
            intersects for some keypoint.
    """
    m = np.asarray(mask)
    vf = np.asarray(vectors)
    if m.ndim != 2:
        raise ShapeError(f"mask must be (H, W), got {m.shape}", field="mask")
    if vf.ndim != 3 or vf.shape[1:] != m.shape or vf.shape[0] % 2 or vf.shape[0] == 0:
        raise ShapeError(
            f"vectors must be (2K, H, W) with (H, W) = {m.shape}, got {vf.shape}", field="vectors"
        )
    if hypotheses < 1 or not (0.0 < cosine_threshold < 1.0):
        raise ShapeError(
            "hypotheses must be >= 1 and cosine_threshold in (0, 1)", field="cosine_threshold"
        )
    H, W = m.shape
    n_kp = vf.shape[0] // 2
    rng = np.random.default_rng(seed)

    flat = np.flatnonzero(as_mask(m).reshape(-1))
    if max_pixels is not None and flat.size > max_pixels:
        flat = np.sort(rng.choice(flat, size=int(max_pixels), replace=False))
    n_px = flat.size
    if n_px < max(2, min_pixels):
        raise DegenerateInput(
            f"only {n_px} mask pixels to vote with (need {max(2, min_pixels)})", field="mask"
        )
    # pixel coordinates relative to the map centre keep the float32 expansions well conditioned
    ox, oy = (W - 1) / 2.0, (H - 1) / 2.0
    px = (flat % W).astype(np.float32) - np.float32(ox)
    py = (flat // W).astype(np.float32) - np.float32(oy)
    v = vf.reshape(n_kp, 2, H * W)[:, :, flat].astype(np.float32)  # (K, 2, P)
    norm2 = v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1]
    good = np.isfinite(norm2) & (norm2 > 1e-12)
    if good.all():
        v /= np.sqrt(norm2)[:, None, :]
    else:  # zero or non-finite vectors become (0, 0): they never vote
        inv = np.divide(1.0, np.sqrt(norm2), out=np.zeros_like(norm2), where=good)
        v = np.where(good[:, None, :], v * inv[:, None, :], np.float32(0.0))
    vx, vy = v[:, 0], v[:, 1]  # (K, P)

    # --- hypotheses: intersections of the lines of random pixel pairs, (K, Hh) ----------------
    pairs = rng.integers(0, n_px, size=(n_kp, hypotheses, 2))
    i, j = pairs[..., 0], pairs[..., 1]
    k_idx = np.arange(n_kp)[:, None]
    v1x, v1y, v2x, v2y = vx[k_idx, i], vy[k_idx, i], vx[k_idx, j], vy[k_idx, j]
    dx, dy = px[j] - px[i], py[j] - py[i]
    cross = v1x * v2y - v1y * v2x
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (dx * v2y - dy * v2x) / cross
    hx = px[i] + s * v1x
    hy = py[i] + s * v1y
    far = np.float32(_MAX_DISTANCE_FACTOR * max(H, W))
    ok = (np.abs(cross) > _PARALLEL_EPS) & (i != j) & (np.abs(hx) < far) & (np.abs(hy) < far)
    hx = np.where(ok, hx, np.float32(0.0))
    hy = np.where(ok, hy, np.float32(0.0))
    if not ok.any(axis=1).all():
        raise DegenerateInput("no two pixel lines intersect for some keypoint", field="vectors")

    # --- votes: every (keypoint, candidate, pixel) in one compiled pass ----------------------
    c2 = np.float32(cosine_threshold**2)
    counts = _count_votes(px, py, np.ascontiguousarray(vx), np.ascontiguousarray(vy), hx, hy, c2)
    counts[~ok] = 0

    best = np.argmax(counts, axis=1)
    votes = counts[np.arange(n_kp), best]
    bx, by = (
        hx[np.arange(n_kp), best].astype(np.float64),
        hy[np.arange(n_kp), best].astype(np.float64),
    )
    # inliers of the best candidate (K, P), then the least-squares intersection of their lines
    inl_best = _voters(
        px, py, np.ascontiguousarray(vx), np.ascontiguousarray(vy),
        bx.astype(np.float32), by.astype(np.float32), c2,
    ) & good  # fmt: skip
    means = _line_intersections(px, py, v, inl_best, np.stack([bx, by], axis=1))

    wts = counts.astype(np.float64)
    wsum = wts.sum(axis=1)
    dh = np.stack([hx, hy], axis=2).astype(np.float64) - means[:, None, :]  # (K, Hh, 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        cov = np.matmul((dh * wts[:, :, None]).transpose(0, 2, 1), dh) / wsum[:, None, None]
    cov[wsum == 0] = np.nan
    means = means + np.array([ox, oy])
    return VotingResult(means, cov, votes.astype(np.int64), votes / float(n_px))


def _line_intersections(
    px: NDArray[np.float32],
    py: NDArray[np.float32],
    v: NDArray[np.float32],
    inl: NDArray[np.bool_],
    fallback: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Per keypoint, the point minimising the squared distances to the inlier pixels' lines.

    ``px, py`` (P,) pixel coordinates; ``v`` (K, 2, P) unit directions of the pixels' lines;
    ``inl`` (K, P) the pixels that count; ``fallback`` (K, 2) where the lines are near parallel.
    """
    n = np.stack([-v[:, 1], v[:, 0]], axis=1).astype(np.float64)  # (K, 2, P) line normals
    nw = n * inl.astype(np.float64)[:, None, :]
    b = n[:, 0] * px + n[:, 1] * py  # (K, P) n . p
    A = np.matmul(nw, n.transpose(0, 2, 1))  # (K, 2, 2) sum of w n n^T
    rhs = np.matmul(nw, b[:, :, None])[..., 0]  # (K, 2) sum of w n (n . p)
    det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] ** 2
    tr = A[:, 0, 0] + A[:, 1, 1]
    well = det > 1e-6 * np.maximum(tr, 1e-12) ** 2
    out = fallback.copy()
    if well.any():
        out[well] = np.linalg.solve(A[well], rhs[well][..., None])[..., 0]
    return out


@kernel
def _count_votes(
    px: NDArray[np.float32],
    py: NDArray[np.float32],
    vx: NDArray[np.float32],
    vy: NDArray[np.float32],
    hx: NDArray[np.float32],
    hy: NDArray[np.float32],
    c2: np.float32,
) -> NDArray[np.int64]:
    """(K, Hh) number of pixels ``(px, py)`` (P,) whose unit vectors ``(vx, vy)`` (K, P) point
    at each candidate ``(hx, hy)`` (K, Hh) within the cosine ``sqrt(c2)``; float32 throughout,
    as the inputs."""
    n_kp, n_h = hx.shape
    counts = np.zeros((n_kp, n_h), dtype=np.int64)
    for k in range(n_kp):
        for h in range(n_h):
            ax, ay = hx[k, h], hy[k, h]
            n = 0
            for p in range(px.shape[0]):
                if _votes(ax - px[p], ay - py[p], vx[k, p], vy[k, p], c2):
                    n += 1
            counts[k, h] = n
    return counts


@kernel
def _voters(
    px: NDArray[np.float32],
    py: NDArray[np.float32],
    vx: NDArray[np.float32],
    vy: NDArray[np.float32],
    bx: NDArray[np.float32],
    by: NDArray[np.float32],
    c2: np.float32,
) -> NDArray[np.bool_]:
    """(K, P) which pixels vote for each keypoint's point ``(bx[k], by[k])`` (as
    :func:`_count_votes` counts them)."""
    out = np.empty(vx.shape, dtype=np.bool_)
    for k in range(vx.shape[0]):
        for p in range(px.shape[0]):
            out[k, p] = _votes(bx[k] - px[p], by[k] - py[p], vx[k, p], vy[k, p], c2)
    return out


@kernel
def _votes(
    dx: np.float32, dy: np.float32, vx: np.float32, vy: np.float32, c2: np.float32
) -> np.bool_:
    """Whether a pixel with unit vector ``(vx, vy)`` votes for the point ``(dx, dy)`` away:
    ``v.d > 0`` and ``(v.d)^2 > c^2 |d|^2``, i.e. the cosine exceeds ``c`` (float32 in, as the
    callers' arrays)."""
    d = vx * dx + vy * dy
    return d > 0 and d * d > c2 * (dx * dx + dy * dy)


def warm_up() -> None:
    """Compile (or load from numba's cache) the vote counting."""
    rng = np.random.default_rng(0)
    mask = np.ones((8, 8), dtype=bool)
    vectors = rng.normal(size=(2, 8, 8)).astype(np.float32)
    vote_keypoints(mask, vectors, hypotheses=4)
