"""Keypoints as a 2D keypoint model gives them, for the PnP tests and the geometry benchmarks."""

from __future__ import annotations

import numpy as np


def keypoint_model_output(
    uv_true_px: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``uv_true_px`` (K, 2) with 2 px Gaussian noise on all but 2 keypoints, those 2 moved
    20-60 px in a random direction; confidences 0.6-1.0 on the others and 0.1-0.4 on the 2 (a
    keypoint model is least sure where it is wrong).

    Returns ``(uv_px, weights, outliers)``: (K, 2) pixels, (K,) confidences, (2,) indices.
    """
    k = len(uv_true_px)
    uv = uv_true_px + rng.normal(0, 2.0, (k, 2))
    out = rng.choice(k, 2, replace=False)
    direction = rng.normal(size=(2, 2))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    uv[out] += direction * rng.uniform(20.0, 60.0, (2, 1))
    w = rng.uniform(0.6, 1.0, k)
    w[out] = rng.uniform(0.1, 0.4, 2)
    return uv, w, out
