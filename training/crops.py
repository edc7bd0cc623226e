"""Crops and depth points exactly as docs/model-contracts.md defines them (numpy + OpenCV).

Used by training (with box jitter) and by evaluation (with detector boxes).
"""

from __future__ import annotations

import cv2
import numpy as np

MEAN = np.array([0.485, 0.456, 0.406], np.float32)
STD = np.array([0.229, 0.224, 0.225], np.float32)


def normalise(rgb: np.ndarray) -> np.ndarray:
    """uint8 [...,H,W,3] RGB -> float32 [...,3,H,W]: x/255, then (x - mean) / std."""
    x = (rgb.astype(np.float32) / 255.0 - MEAN) / STD
    return np.moveaxis(x, -1, -3)


def crop_window(box_xywh: np.ndarray, padding: float) -> tuple[float, float, float]:
    """Square crop window (x0, y0, side) in image pixels: side = padding * max(w, h), centred."""
    x, y, w, h = (float(v) for v in box_xywh)
    side = max(padding * max(w, h), 1.0)
    return x + w / 2 - side / 2, y + h / 2 - side / 2, side


def crop_square(rgb: np.ndarray, window: tuple[float, float, float], size: int) -> np.ndarray:
    """Crop window (x0, y0, side) of a uint8 [H,W,3] image to [size,size,3]; zeros outside.

    Crop pixel (j, i) samples image pixel (x0 + j * side / size, y0 + i * side / size), so a
    crop-normalised coordinate x maps to u = x0 + x * side.
    """
    x0, y0, side = window
    s = side / size
    M = np.array([[s, 0, x0], [0, s, y0]], np.float64)
    return cv2.warpAffine(rgb, M, (size, size), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=(0, 0, 0))


def box_pixels(depth_mm: np.ndarray, box_xywh: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(v, u) int arrays of the pixels inside the box with valid depth (> 0), row-major order."""
    H, W = depth_mm.shape
    x, y, w, h = (float(v) for v in box_xywh)
    u0, v0 = max(int(np.floor(x)), 0), max(int(np.floor(y)), 0)
    u1, v1 = min(int(np.ceil(x + w)), W), min(int(np.ceil(y + h)), H)
    if u1 <= u0 or v1 <= v0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    vv, uu = np.nonzero(depth_mm[v0:v1, u0:u1] > 0)
    return vv + v0, uu + u0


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


def backproject(depth_mm: np.ndarray, K: np.ndarray, v: np.ndarray, u: np.ndarray) -> np.ndarray:
    """float32 [M,3] camera-frame points in metres of pixels (v, u)."""
    z = depth_mm[v, u].astype(np.float64) / 1000.0
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z], 1).astype(np.float32)


def box_points(depth_mm: np.ndarray, K: np.ndarray, box_xywh: np.ndarray, n: int,
               rng: np.random.Generator | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Depth points of a box for RGB-D models.

    Returns (points_m [n,3] float32 minus centroid, centroid_m [3], v [n], u [n]); all zeros
    (and empty v, u) when the box has no valid depth.
    """
    v, u = box_pixels(depth_mm, box_xywh)
    idx = sample_indices(len(v), n, rng)
    if len(idx) == 0:
        return np.zeros((n, 3), np.float32), np.zeros(3, np.float32), v[:0], u[:0]
    v, u = v[idx], u[idx]
    pts = backproject(depth_mm, K, v, u)
    c = pts.mean(0)
    return pts - c, c, v, u
