"""Training's model inputs are the service's: normalisation, boxes in xyxy, depth points."""

from __future__ import annotations

import numpy as np

from service.geometry.backproject import backproject_depth
from service.pipeline.preprocess import Normalisation
from training.build_store import MEAN, SCALE, STD
from training.crops import box_points, normalise, sample_indices, xyxy_from_xywh

K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])


def test_normalise_is_what_the_service_feeds_the_bundled_models() -> None:
    # the service builds its Normalisation from the manifest that build_store writes
    served = Normalisation(channel_order="rgb", scale=SCALE, mean=tuple(MEAN), std=tuple(STD))
    rgb = np.random.default_rng(0).integers(0, 256, size=(48, 64, 3), dtype=np.uint8)
    ours = normalise(rgb)
    assert ours.shape == (3, 48, 64) and ours.dtype == np.float32
    assert np.array_equal(ours, served.to_chw(rgb))


def test_xyxy_from_bop_xywh() -> None:
    assert xyxy_from_xywh(np.array([300.5, 200.25, 80.0, 50.0])).tolist() == [
        300.5,
        200.25,
        380.5,
        250.25,
    ]


def test_box_points_are_the_service_backprojection_and_reproject_to_their_pixels() -> None:
    depth = np.zeros((480, 640), np.uint16)
    depth[100:150, 200:260] = 800
    box = np.array([190.0, 90.0, 290.0, 190.0])
    pts, c, v, u = box_points(depth, K, box, 5000)
    assert pts.shape == (5000, 3) and pts.dtype == np.float32
    assert len(set(zip(v.tolist(), u.tolist(), strict=True))) == 50 * 60  # every pixel, repeats
    cam = pts + c
    assert np.allclose(cam[:, 2], 0.8)
    uv = cam @ K.T
    assert np.allclose(uv[:, 0] / uv[:, 2], u, atol=1e-3)
    assert np.allclose(uv[:, 1] / uv[:, 2], v, atol=1e-3)
    # evenly spaced when there are enough: a subset of the service's own points
    few, c2, _, _ = box_points(depth, K, box, 256)
    served = backproject_depth(depth, K, 1.0, box_xyxy=box)
    assert {tuple(p) for p in (few + c2).round(5)} <= {tuple(p) for p in served.round(5)}


def test_box_points_without_depth_are_zeros() -> None:
    pts, c, v, u = box_points(np.zeros((48, 64), np.uint16), K, np.array([0, 0, 10, 10]), 8)
    assert not pts.any() and not c.any() and len(v) == len(u) == 0


def test_sample_indices_deterministic_with_repetition() -> None:
    assert np.array_equal(sample_indices(3, 7), [0, 1, 2, 0, 1, 2, 0])
    idx = sample_indices(1000, 256)
    assert len(idx) == 256 and len(set(idx.tolist())) == 256
    assert len(sample_indices(0, 5)) == 0
    rng_idx = sample_indices(10, 20, np.random.default_rng(0))
    assert len(rng_idx) == 20 and rng_idx.max() < 10
