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


def crop_window(box_xyxy: np.ndarray | tuple[float, ...], padding: float) -> CropWindow:
    """Square window of side ``padding * max(w, h)`` centred on the box centre."""
    x1, y1, x2, y2 = (float(v) for v in box_xyxy)
    side = max(padding * max(x2 - x1, y2 - y1), 1.0)
    cx, cy = 0.5 * (x1 + x2), 0.5 * (y1 + y2)
    return CropWindow(x0=cx - 0.5 * side, y0=cy - 0.5 * side, side=side)
