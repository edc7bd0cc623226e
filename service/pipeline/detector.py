"""Detections in image pixels: a detector kind's decoded boxes mapped back through the letterbox.

Decoding itself is each detector kind's step (``service.kinds.detect``); its names are re-exported
here for the code that imports them from this module.
"""

from __future__ import annotations

import numpy as np

from service.kinds.detect import Detections, decode_end2end, decode_yolov8, nms_classwise
from service.pipeline.preprocess import Letterbox

__all__ = [
    "Detections",
    "decode_end2end",
    "decode_yolov8",
    "in_image",
    "nms_classwise",
]


def in_image(det: Detections, letterbox: Letterbox, image_hw: tuple[int, int]) -> Detections:
    """Boxes from detector-input pixels to image pixels, clipped to the image; boxes thinner than
    a pixel once clipped are dropped."""
    h, w = image_hw
    boxes = letterbox.to_image_xyxy(det.boxes_xyxy)
    boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], 0, w)
    boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], 0, h)
    keep = (boxes[:, 2] - boxes[:, 0] >= 1) & (boxes[:, 3] - boxes[:, 1] >= 1)
    return Detections(boxes[keep], det.scores[keep], det.class_idx[keep])
