"""Line charts drawn with OpenCV (no matplotlib): several series against one x axis."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

# BGR, colour-blind-friendly (Okabe-Ito)
PALETTE = [(178, 114, 0), (0, 94, 213), (115, 158, 0), (167, 121, 204), (66, 228, 240)]
_FONT = cv2.FONT_HERSHEY_SIMPLEX


@dataclass(frozen=True)
class Series:
    label: str
    x: Sequence[float]
    y: Sequence[float]


def _nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    if hi <= lo:
        hi = lo + 1.0
    raw = (hi - lo) / n
    mag = 10 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    start = math.floor(lo / step) * step
    return [start + i * step for i in range(int(math.ceil((hi - start) / step)) + 1)]


def _fmt(v: float) -> str:
    return f"{v:.3g}" if abs(v) < 1e4 else f"{v:.0e}"


def line_chart(
    series: Sequence[Series],
    *,
    title: str,
    x_label: str,
    y_label: str,
    log2_x: bool = True,
    size: tuple[int, int] = (440, 640),
) -> np.ndarray:
    """(H, W, 3) uint8 BGR chart; x on a log2 scale by default (concurrency 1, 2, 4, ...)."""
    h, w = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 70, 20, 62, 55
    xs = [x for s in series for x in s.x]
    ys = [y for s in series for y in s.y if math.isfinite(y)]
    cv2.putText(img, title, (left, 25), _FONT, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    if not xs or not ys:
        cv2.putText(img, "no data", (w // 2 - 40, h // 2), _FONT, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
        return img

    def tx(v: float) -> float:
        return math.log2(v) if log2_x and v > 0 else v

    x_lo, x_hi = tx(min(xs)), tx(max(xs))
    if x_hi <= x_lo:
        x_lo, x_hi = x_lo - 1.0, x_hi + 1.0
    y_ticks = _nice_ticks(0.0, max(ys) * 1.05)
    y_lo, y_hi = y_ticks[0], y_ticks[-1]

    def px(x: float, y: float) -> tuple[int, int]:
        u = left + (tx(x) - x_lo) / (x_hi - x_lo) * (w - left - right)
        v = h - bottom - (y - y_lo) / (y_hi - y_lo) * (h - top - bottom)
        return int(round(u)), int(round(v))

    for t in y_ticks:
        _, v = px(min(xs), t)
        cv2.line(img, (left, v), (w - right, v), (230, 230, 230), 1)
        cv2.putText(img, _fmt(t), (5, v + 4), _FONT, 0.4, (60, 60, 60), 1, cv2.LINE_AA)
    x_ticks = (
        sorted(set(xs))
        if log2_x
        else [t for t in _nice_ticks(min(xs), max(xs)) if min(xs) <= t <= max(xs)]
    )
    for x in x_ticks:
        u, _ = px(x, y_lo)
        cv2.line(img, (u, h - bottom), (u, h - bottom + 4), (60, 60, 60), 1)
        cv2.putText(
            img, _fmt(x), (u - 8, h - bottom + 18), _FONT, 0.4, (60, 60, 60), 1, cv2.LINE_AA
        )
    cv2.rectangle(img, (left, top), (w - right, h - bottom), (60, 60, 60), 1)
    cv2.putText(img, x_label, (w // 2 - 50, h - 12), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, y_label, (left + 5, top + 15), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    for i, s in enumerate(series):
        colour = PALETTE[i % len(PALETTE)]
        pts = [px(x, y) for x, y in zip(s.x, s.y, strict=True) if math.isfinite(y)]
        for a, b in zip(pts, pts[1:], strict=False):
            cv2.line(img, a, b, colour, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, p, 4, colour, -1, cv2.LINE_AA)
        # legend in the top margin, left to right
        lx = left + sum(40 + 8 * len(t.label[:22]) for t in series[:i])
        cv2.line(img, (lx, top - 14), (lx + 20, top - 14), colour, 2)
        cv2.putText(img, s.label[:22], (lx + 25, top - 10), _FONT, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def side_by_side(*charts: np.ndarray) -> np.ndarray:
    """Charts of one height placed left to right."""
    return np.concatenate(charts, axis=1)


def write_png(path: str, img: np.ndarray) -> None:
    if not cv2.imwrite(path, img):
        raise OSError(f"could not write {path}")
