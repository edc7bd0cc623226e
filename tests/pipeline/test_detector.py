"""The pipeline's detector side: letterbox mapping, boxes back in image pixels, crop windows."""

from __future__ import annotations

import numpy as np
import pytest

from service.pipeline.detector import Detections, in_image
from service.pipeline.preprocess import crop_window, letterbox_image, letterbox_params


def test_letterbox_round_trip() -> None:
    lb = letterbox_params((480, 640), (320, 320))
    assert lb.scale == 0.5 and lb.pad_x == 0 and lb.pad_y == 40
    box_img = np.array([[100.0, 50.0, 300.0, 400.0]])
    box_in = box_img * 0.5 + [0, 40, 0, 40]
    np.testing.assert_allclose(lb.to_image_xyxy(box_in), box_img)
    img = np.full((480, 640, 3), 200, np.uint8)
    out, _ = letterbox_image(img, (320, 320))
    assert out.shape == (320, 320, 3) and out[0, 0, 0] == 114 and out[160, 160, 0] == 200


def test_boxes_map_back_to_the_image_and_are_clipped() -> None:
    lb = letterbox_params((480, 640), (320, 320))  # scale 0.5, pad_y 40
    boxes_in = np.array([[50.0, 65.0, 150.0, 240.0], [-20.0, 30.0, 10.0, 60.0], [0, 0, 0.2, 50]])
    det = Detections(boxes_in, np.array([0.9, 0.8, 0.7]), np.array([0, 1, 1]))
    out = in_image(det, lb, (480, 640))
    np.testing.assert_allclose(out.boxes_xyxy, [[100, 50, 300, 400], [0, 0, 20, 40]])
    assert out.scores.tolist() == [0.9, 0.8] and out.class_idx.tolist() == [0, 1]


def test_crop_window_is_square_and_centred() -> None:
    w = crop_window((100, 100, 140, 120), 1.5)
    assert w.side == pytest.approx(60) and w.x0 == pytest.approx(90) and w.y0 == pytest.approx(80)
    np.testing.assert_allclose(
        w.to_image_px(w.to_crop_norm(np.array([[123.0, 97.0]]))), [[123.0, 97.0]]
    )
