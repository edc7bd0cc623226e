"""Training crops and depth points follow the model contract, as the service does."""

from __future__ import annotations

import numpy as np
import pytest

from training.crops import backproject, box_pixels, crop_square, crop_window, sample_indices


def test_crop_window_is_padded_square_centred_on_box() -> None:
    x0, y0, side = crop_window(np.array([100.0, 50.0, 40.0, 20.0]), 1.5)
    assert side == pytest.approx(60.0)
    assert (x0 + side / 2, y0 + side / 2) == pytest.approx((120.0, 60.0))


def test_crop_maps_normalised_coordinates_to_image_pixels() -> None:
    rgb = np.zeros((120, 160, 3), np.uint8)
    rgb[40, 70] = 255  # one bright pixel at u=70, v=40
    win = (50.0, 20.0, 64.0)
    crop = crop_square(rgb, win, 64)  # 1 crop px per image px
    i, j = np.unravel_index(crop[..., 0].argmax(), crop.shape[:2])
    # crop-normalised x = j / size maps to u = x0 + x * side
    assert win[0] + j / 64 * win[2] == pytest.approx(70.0)
    assert win[1] + i / 64 * win[2] == pytest.approx(40.0)


def test_crop_is_zero_outside_the_image() -> None:
    rgb = np.full((10, 10, 3), 200, np.uint8)
    crop = crop_square(rgb, (-10.0, -10.0, 20.0), 20)
    assert crop[:5, :5].max() == 0 and crop[15:, 15:].min() == 200


def test_matches_the_service_crop_when_available() -> None:
    pre = pytest.importorskip("service.pipeline.preprocess")
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, size=(480, 640, 3), dtype=np.uint8)
    box = np.array([300.5, 200.25, 80.0, 50.0])
    ours = crop_square(rgb, crop_window(box, 1.2), 64)
    w = pre.crop_window(np.array([box[0], box[1], box[0] + box[2], box[1] + box[3]]), 1.2)
    theirs = pre.crop_and_resize(rgb, w, 64)
    assert np.abs(ours.astype(int) - theirs.astype(int)).max() <= 1


def test_backprojected_box_points_reproject_to_their_pixels() -> None:
    K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])
    depth = np.zeros((480, 640), np.float32)
    depth[100:150, 200:260] = 800.0
    v, u = box_pixels(depth, np.array([190.0, 90.0, 100.0, 100.0]))
    assert len(v) == 50 * 60
    pts = backproject(depth, K, v, u)
    assert np.allclose(pts[:, 2], 0.8)
    uv = pts @ K.T
    assert np.allclose(uv[:, 0] / uv[:, 2], u, atol=1e-3)
    assert np.allclose(uv[:, 1] / uv[:, 2], v, atol=1e-3)


def test_sample_indices_deterministic_with_repetition() -> None:
    assert np.array_equal(sample_indices(3, 7), [0, 1, 2, 0, 1, 2, 0])
    idx = sample_indices(1000, 256)
    assert len(idx) == 256 and len(set(idx.tolist())) == 256
    assert len(sample_indices(0, 5)) == 0
