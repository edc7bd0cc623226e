"""Camera sensor models for the synthetic frames: RGB artefacts and a Kinect-like depth sensor."""

from __future__ import annotations

import cv2
import numpy as np


def rgb_artefacts(rng: np.random.Generator, rgb: np.ndarray) -> np.ndarray:
    """Blur, gain/gamma, sensor noise on a uint8 [H,W,3] image (JPEG happens when it is saved)."""
    img = rgb.astype(np.float32)
    if rng.uniform() < 0.6:
        sigma = rng.uniform(0.3, 1.4)
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    if rng.uniform() < 0.2:  # short motion blur
        k = int(rng.integers(3, 8))
        kernel = np.zeros((k, k), np.float32)
        kernel[k // 2, :] = 1.0 / k
        M = cv2.getRotationMatrix2D((k / 2 - 0.5, k / 2 - 0.5), rng.uniform(0, 180), 1.0)
        kernel = cv2.warpAffine(kernel, M, (k, k))
        img = cv2.filter2D(img, -1, kernel / max(kernel.sum(), 1e-6))
    gain = rng.uniform(0.75, 1.25)
    gamma = rng.uniform(0.8, 1.25)
    img = 255.0 * np.clip(img * gain / 255.0, 0, 1) ** gamma
    img += rng.uniform(-12, 12, size=3).astype(np.float32)  # white-balance shift
    sigma_n = rng.uniform(1.0, 7.0)
    img += rng.normal(0, sigma_n, size=img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8)


def kinect_depth(rng: np.random.Generator, depth_m: np.ndarray, rgb: np.ndarray) -> np.ndarray:
    """Kinect-v1-like depth in mm (uint16 [H,W], 0 = missing) from ideal camera z in metres.

    Missing depth at depth discontinuities and on dark or saturated surfaces, random holes,
    depth-dependent noise, disparity quantisation, then rounding to mm.
    """
    z = depth_m.astype(np.float32)
    valid = z > 0
    # discontinuities: a 3x3 max-min range above 2.5 cm
    zmax = cv2.dilate(np.where(valid, z, 0), np.ones((3, 3), np.uint8))
    zmin = -cv2.dilate(np.where(valid, -z, -10.0), np.ones((3, 3), np.uint8))
    edge = (zmax - zmin) > 0.025
    if rng.uniform() < 0.7:
        edge = cv2.dilate(edge.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    drop = edge & (rng.uniform(size=z.shape) < rng.uniform(0.5, 1.0))
    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    drop |= (gray < rng.uniform(10, 30)) & (rng.uniform(size=z.shape) < 0.6)
    drop |= (gray > 250) & (rng.uniform(size=z.shape) < 0.8)
    # random blob holes
    holes = np.zeros(z.shape, np.uint8)
    for _ in range(int(rng.integers(0, 6))):
        c = rng.integers(0, [z.shape[1], z.shape[0]])
        cv2.circle(holes, (int(c[0]), int(c[1])), int(rng.integers(2, 12)), 1, -1)
    drop |= holes > 0
    # noise grows with z^2 (about 1.5 mm at 1 m), then disparity quantisation (~2.9 mm at 1 m)
    sigma_mm = 0.5 + 1.5 * z**2
    z_mm = z * 1000.0 + rng.normal(size=z.shape).astype(np.float32) * sigma_mm
    step_mm = np.maximum(2.85 * z**2, 1.0)
    z_mm = np.round(z_mm / step_mm) * step_mm
    out = np.where(valid & ~drop & (z_mm > 0), np.round(z_mm), 0)
    return np.clip(out, 0, 65535).astype(np.uint16)
