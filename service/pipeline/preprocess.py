"""Image -> network-input tensors: letterboxing for the detector, square crops for pose models.

The conventions here are the model contracts (docs/model-contracts.md); test fixtures and training
code import them so that all sides agree to the pixel. The crop window itself lives in
``service.kinds.crop`` (the pose kinds' solve steps read it) and is re-exported here.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from service.kinds.crop import CropWindow, crop_window

__all__ = [
    "LETTERBOX_FILL",
    "CropWindow",
    "Letterbox",
    "Normalisation",
    "crop_and_resize",
    "crop_window",
    "letterbox_image",
    "letterbox_params",
]

LETTERBOX_FILL = 114


@dataclass(frozen=True)
class Letterbox:
    """Maps image pixels to network-input pixels: ``x_in = x_img * scale + pad_x``."""

    scale: float
    pad_x: float
    pad_y: float

    def to_image_xyxy(self, boxes_in: np.ndarray) -> np.ndarray:
        """(N, 4) boxes in network-input pixels -> (N, 4) boxes in image pixels."""
        out = boxes_in.astype(np.float64).copy()
        out[:, [0, 2]] = (out[:, [0, 2]] - self.pad_x) / self.scale
        out[:, [1, 3]] = (out[:, [1, 3]] - self.pad_y) / self.scale
        return out


def letterbox_params(image_hw: tuple[int, int], input_hw: tuple[int, int]) -> Letterbox:
    """Scale that fits the image inside the input keeping aspect, centred with integer padding."""
    h, w = image_hw
    in_h, in_w = input_hw
    scale = min(in_h / h, in_w / w)
    new_w, new_h = max(1, round(w * scale)), max(1, round(h * scale))
    return Letterbox(
        scale=scale, pad_x=float((in_w - new_w) // 2), pad_y=float((in_h - new_h) // 2)
    )


@dataclass(frozen=True)
class Normalisation:
    """Pixel normalisation of a model: ``(pixel * scale - mean) / std`` in ``channel_order``.

    :meth:`to_chw` looks each 8-bit value up in a per-channel table of that formula, computed
    once by :meth:`formula` itself (the same float32 operations, so the same bits), and writes
    each channel plane straight into the (3, H, W) tensor: one pass instead of five (about 8x
    less CPU on a detector input, 6x on a crop; docs/performance-profile.md).
    """

    channel_order: str = "rgb"
    scale: float = 1.0 / 255.0
    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    std: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def formula(self, rgb_hwc_u8: np.ndarray) -> np.ndarray:
        """(H, W, 3) RGB -> (3, H, W) float32 normalised, elementwise in numpy (the reference
        :meth:`to_chw` agrees with bit for bit, and the path for other dtypes)."""
        img = rgb_hwc_u8 if self.channel_order == "rgb" else rgb_hwc_u8[:, :, ::-1]
        x = img.astype(np.float32) * np.float32(self.scale)
        x -= np.asarray(self.mean, dtype=np.float32)
        x /= np.asarray(self.std, dtype=np.float32)
        return np.ascontiguousarray(x.transpose(2, 0, 1))

    @cached_property
    def _tables(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per output channel, the (256, 1) float32 value of every 8-bit input of its source
        channel."""
        ramp = np.repeat(np.arange(256, dtype=np.uint8).reshape(256, 1, 1), 3, axis=2)
        t = self.formula(ramp)  # (3, 256, 1); channel_order already applied
        return t[0].copy(), t[1].copy(), t[2].copy()

    def to_chw(self, rgb_hwc_u8: np.ndarray) -> np.ndarray:
        """(H, W, 3) uint8 RGB -> (3, H, W) float32 normalised."""
        if rgb_hwc_u8.dtype != np.uint8 or rgb_hwc_u8.ndim != 3 or rgb_hwc_u8.shape[2] != 3:
            return self.formula(rgb_hwc_u8)
        planes = cv2.split(rgb_hwc_u8)
        if self.channel_order != "rgb":
            planes = planes[::-1]
        out = np.empty((3, *rgb_hwc_u8.shape[:2]), dtype=np.float32)
        for plane, table, dst in zip(planes, self._tables, out, strict=True):
            got = cv2.LUT(plane, table, dst=dst)
            if got is not dst and not np.shares_memory(got, dst):  # OpenCV reallocated it
                dst[...] = got
        return out


def letterbox_image(
    rgb_hwc_u8: np.ndarray, input_hw: tuple[int, int]
) -> tuple[np.ndarray, Letterbox]:
    """Resize keeping aspect and pad with grey to ``input_hw``; returns (H_in, W_in, 3) uint8."""
    lb = letterbox_params(rgb_hwc_u8.shape[:2], input_hw)
    in_h, in_w = input_hw
    new_w = max(1, round(rgb_hwc_u8.shape[1] * lb.scale))
    new_h = max(1, round(rgb_hwc_u8.shape[0] * lb.scale))
    resized = cv2.resize(rgb_hwc_u8, (new_w, new_h), interpolation=cv2.INTER_LINEAR)
    px, py = int(lb.pad_x), int(lb.pad_y)
    out = cv2.copyMakeBorder(
        resized,
        py,
        in_h - new_h - py,
        px,
        in_w - new_w - px,
        cv2.BORDER_CONSTANT,
        value=(LETTERBOX_FILL,) * 3,
    )
    return out, lb


def crop_and_resize(rgb_hwc_u8: np.ndarray, window: CropWindow, size: int) -> np.ndarray:
    """Cut the window (zero outside the image) and resize to ``size x size`` in one warp."""
    s = size / window.side
    M = np.array([[s, 0.0, -window.x0 * s], [0.0, s, -window.y0 * s]], dtype=np.float64)
    return cv2.warpAffine(
        rgb_hwc_u8,
        M,
        (size, size),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(0, 0, 0),
    )
