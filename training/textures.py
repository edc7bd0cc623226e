"""Procedural textures and backgrounds for domain randomisation (uint8 RGB, numpy + OpenCV)."""

from __future__ import annotations

import cv2
import numpy as np


def _noise(rng: np.random.Generator, h: int, w: int, octaves: int = 4) -> np.ndarray:
    """Fractal value noise in 0..1, float32 [h,w]."""
    out = np.zeros((h, w), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        cells = 2 ** (o + 2)
        small = rng.uniform(0, 1, size=(cells, cells)).astype(np.float32)
        out += amp * cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= 0.5
    out /= total
    return np.clip((out - out.min()) / (np.ptp(out) + 1e-6), 0, 1)


def _color(rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(0, 255, size=3).astype(np.float32)


def random_texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """A random surface texture (noise, wood-like stripes, checker, patches), uint8 [s,s,3]."""
    kind = rng.integers(0, 4)
    c1, c2 = _color(rng), _color(rng)
    if kind == 0:
        t = _noise(rng, size, size)[..., None]
    elif kind == 1:
        x = np.linspace(0, rng.uniform(4, 30), size)[None, :] + 3 * _noise(rng, size, size)
        t = (0.5 + 0.5 * np.sin(x))[..., None]
    elif kind == 2:
        n = int(rng.integers(2, 12))
        yy, xx = np.mgrid[0:size, 0:size] * n // size
        t = ((yy + xx) % 2).astype(np.float32)[..., None]
        t = 0.7 * t + 0.3 * _noise(rng, size, size)[..., None]
    else:
        img = np.empty((size, size, 3), np.float32)
        img[:] = c1
        for _ in range(int(rng.integers(5, 40))):
            p = rng.integers(0, size, size=2)
            r = int(rng.integers(4, size // 4))
            cv2.circle(img, (int(p[0]), int(p[1])), r, _color(rng).tolist(), -1)
        return np.clip(img, 0, 255).astype(np.uint8)
    img = c1 * (1 - t) + c2 * t
    return np.clip(img, 0, 255).astype(np.uint8)


def random_background(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """A cluttered random background image, uint8 [height,width,3]."""
    small_w, small_h = width // 4, height // 4
    img = random_texture(rng, 128)
    img = cv2.resize(img, (small_w, small_h)).astype(np.float32)
    for _ in range(int(rng.integers(3, 25))):
        col = _color(rng).tolist()
        p = rng.integers(0, [small_w, small_h])
        if rng.uniform() < 0.5:
            q = p + rng.integers(-small_w // 3, small_w // 3, size=2)
            cv2.rectangle(img, (int(p[0]), int(p[1])), (int(q[0]), int(q[1])), col, -1)
        else:
            q = rng.integers(0, [small_w, small_h])
            cv2.line(
                img, (int(p[0]), int(p[1])), (int(q[0]), int(q[1])), col, int(rng.integers(1, 6))
            )
    img = cv2.resize(img, (width, height), interpolation=cv2.INTER_LINEAR)
    return np.clip(img, 0, 255).astype(np.uint8)


def wrap_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur of an equirectangular image: wrapping around in x, clamped in y."""
    pad = int(np.ceil(3 * sigma))
    padded = np.pad(img.astype(np.float32), ((pad, pad), (pad, pad), (0, 0)), mode="wrap")
    padded[:pad] = padded[pad]
    padded[-pad:] = padded[-pad - 1]
    out = cv2.GaussianBlur(padded, (0, 0), sigma)[pad:-pad, pad:-pad]
    return np.clip(out, 0, 255).astype(img.dtype)


def gradient_sky(rng: np.random.Generator, width: int = 64, height: int = 32) -> np.ndarray:
    """A procedural equirectangular environment, uint8 [height,width,3] (row 0 up): a zenith ->
    horizon -> ground gradient with a few soft bright patches (lamps, windows)."""
    zenith, horizon = _color(rng), _color(rng)
    horizon = 0.5 * horizon + 0.5 * rng.uniform(150, 255)  # paler towards the horizon
    ground = _color(rng) * rng.uniform(0.2, 0.6)
    v = (np.arange(height, dtype=np.float32) + 0.5) / height  # 0 up .. 1 down
    t_sky = np.clip(v / 0.5, 0, 1)[:, None] ** rng.uniform(0.5, 2.0)
    sky = zenith * (1 - t_sky) + horizon * t_sky
    t_gnd = np.clip((v - 0.5) / 0.5, 0, 1)[:, None] ** 0.5
    col = np.where((v < 0.5)[:, None], sky, horizon * (1 - t_gnd) + ground * t_gnd)
    img = np.repeat(col[:, None, :], width, axis=1).astype(np.float32)
    for _ in range(int(rng.integers(0, 4))):
        c = (int(rng.integers(0, width)), int(rng.integers(1, height // 2)))
        axes = (int(rng.integers(1, width // 8 + 2)), int(rng.integers(1, height // 8 + 2)))
        cv2.ellipse(img, c, axes, 0, 0, 360, rng.uniform(200, 255, size=3).tolist(), -1)
    return wrap_blur(np.clip(img, 0, 255).astype(np.uint8), 1.5)
