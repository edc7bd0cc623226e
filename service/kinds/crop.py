"""The crop window of the pose-model contract: crop-normalised coordinates <-> image pixels.

Every pose kind's 2D outputs are relative to this window (docs/model-contracts.md); it lives here,
below the pipeline, because the pose kinds' solve steps read it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CropWindow:
    """A square window of the image: image pixel ``u = x0 + x_norm * side``."""

    x0: float
    y0: float
    side: float

    def to_image_px(self, pts_norm: np.ndarray) -> np.ndarray:
        """(..., 2) crop-normalised coordinates -> image pixels."""
        return np.asarray(pts_norm, dtype=np.float64) * self.side + np.array([self.x0, self.y0])

    def to_crop_norm(self, uv_px: np.ndarray) -> np.ndarray:
        """(..., 2) image pixels -> crop-normalised coordinates."""
        return (np.asarray(uv_px, dtype=np.float64) - np.array([self.x0, self.y0])) / self.side

    def to_input_px(self, uv_px: np.ndarray, s: int) -> np.ndarray:
        """(..., 2) image pixels -> pixels of the s x s network input, whose pixel i sits at
        image ``x0 + i * side / s`` (the ``points_uv`` input, docs/model-contracts.md); not
        clipped to 0 .. s - 1."""
        offset = np.asarray(uv_px, dtype=np.float64) - np.array([self.x0, self.y0])
        return offset * (s / self.side)

    def map_to_image_px(
        self, x: np.ndarray, y: np.ndarray, m: int, s: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Image pixels (u, v) of coordinates (x, y) on an m x m output map over the s x s crop:
        map cell j covers crop pixels stride*j .. stride*(j+1) - 1 (stride = s / m), so its
        centre is crop pixel (j + 0.5) * stride - 0.5, and crop pixel i sits at image
        x0 + i * side / s (docs/model-contracts.md)."""
        stride, scale = s / m, self.side / s
        u = self.x0 + ((np.asarray(x, np.float64) + 0.5) * stride - 0.5) * scale
        v = self.y0 + ((np.asarray(y, np.float64) + 0.5) * stride - 0.5) * scale
        return u, v


def crop_window(box_xyxy: np.ndarray | tuple[float, ...], padding: float) -> CropWindow:
    """Square window of side ``padding * max(w, h)`` centred on the box centre."""
    x1, y1, x2, y2 = (float(v) for v in box_xyxy)
    side = max(padding * max(x2 - x1, y2 - y1), 1.0)
    cx, cy = 0.5 * (x1 + x2), 0.5 * (y1 + y2)
    return CropWindow(x0=cx - 0.5 * side, y0=cy - 0.5 * side, side=side)
