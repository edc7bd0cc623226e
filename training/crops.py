"""The pose models' inputs in training, made by the service's own code (docs/model-contracts.md).

Boxes are ``(x1, y1, x2, y2)`` image pixels everywhere, as in the service. Crops are
``service.pipeline.preprocess``'s ``crop_window`` + ``crop_and_resize``, so a training crop is
the service's crop to the bit; the pixel normalisation is the service's ``Normalisation`` with the
bundled models' mean and std (also written to their manifests by ``training.build_store``); depth
points are ``service.geometry.backproject``'s back-projection, sampled evenly (deterministic) or
at random (augmentation) here.
"""

from __future__ import annotations

import numpy as np

from service.geometry.backproject import backproject_depth_with_pixels
from service.pipeline.preprocess import Normalisation

__all__ = ["NORMALISATION", "normalise", "xyxy_from_xywh", "sample_indices", "box_points"]

NORMALISATION = Normalisation(
    channel_order="rgb",
    scale=1.0 / 255.0,
    mean=(0.485, 0.456, 0.406),
    std=(0.229, 0.224, 0.225),
)


def normalise(rgb: np.ndarray) -> np.ndarray:
    """uint8 [H,W,3] RGB -> float32 [3,H,W], exactly as the service feeds the bundled models."""
    return NORMALISATION.to_chw(rgb)


def xyxy_from_xywh(box_xywh: np.ndarray) -> np.ndarray:
    """float64 [4] ``(x1, y1, x2, y2)`` of a BOP ``(x, y, w, h)`` box (pixels)."""
    x, y, w, h = (float(v) for v in box_xywh)
    return np.array([x, y, x + w, y + h])


def sample_indices(n_valid: int, n: int, rng: np.random.Generator | None = None) -> np.ndarray:
    """n indices into n_valid items: evenly spaced (deterministic) or random when rng is given;
    with repetition when n_valid < n."""
    if n_valid <= 0:
        return np.zeros(0, np.int64)
    if rng is not None:
        return rng.choice(n_valid, size=n, replace=n_valid < n)
    if n_valid >= n:
        return np.floor(np.arange(n) * (n_valid / n)).astype(np.int64)
    return np.arange(n) % n_valid


def box_points(
    depth_mm: np.ndarray,
    K: np.ndarray,
    box_xyxy: np.ndarray,
    n: int,
    rng: np.random.Generator | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Depth points of a box for the RGB-D models.

    Args:
        depth_mm: [H,W] depth in mm (uint16 or float), 0 = missing.
        K: [3,3] intrinsics, pixels.
        box_xyxy: ``(x1, y1, x2, y2)`` pixels; the pixels it touches are used.
        n: number of points.
        rng: random sampling when given, else evenly spaced.

    Returns:
        (points [n,3] float32 camera frame in metres minus their centroid, centroid [3] m,
        v [n], u [n] pixel rows and columns); zeros (and empty v, u) without valid depth.
    """
    pts, uv = backproject_depth_with_pixels(depth_mm, K, 1.0, box_xyxy=box_xyxy)
    idx = sample_indices(len(pts), n, rng)
    if len(idx) == 0:
        empty = np.zeros(0, np.int64)
        return np.zeros((n, 3), np.float32), np.zeros(3, np.float32), empty, empty
    pts = pts[idx]
    c = pts.mean(0)
    return pts - c, c, uv[idx, 1].astype(np.int64), uv[idx, 0].astype(np.int64)
