from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.errors import DegenerateInput, ShapeError
from service.geometry.voting import vote_keypoints


def _field(
    kps: np.ndarray, size: int, noise_rad: float, seed: int, radius: float = 25.0
) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:size, :size]
    c = (size - 1) / 2
    mask = (xx - c) ** 2 + (yy - c) ** 2 < radius**2
    vec = np.zeros((2 * len(kps), size, size), np.float32)
    for k, (x, y) in enumerate(kps):
        ang = np.arctan2(y - yy, x - xx) + rng.normal(0, noise_rad, (size, size))
        vec[2 * k], vec[2 * k + 1] = np.cos(ang), np.sin(ang)
    return mask, vec


def test_noise_free_field_recovers_keypoints() -> None:
    kps = np.array([[10.5, 20.0], [100.0, 90.25], [64.0, 64.0], [-20.0, 50.0]])
    mask, vec = _field(kps, 128, 0.0, 0)
    res = vote_keypoints(mask, vec)
    np.testing.assert_allclose(res.means_px, kps, atol=1e-2)
    assert res.votes.shape == (4,) and np.all(res.inlier_fraction > 0.99)
    assert res.covariances_px2.shape == (4, 2, 2)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10_000))
def test_property_noisy_fields(seed: int) -> None:
    """0.02 rad direction noise: keypoints within 1.5 px, covariances symmetric PSD."""
    rng = np.random.default_rng(seed)
    kps = rng.uniform(5, 59, (3, 2))
    mask, vec = _field(kps, 64, 0.02, seed, radius=15.0)
    res = vote_keypoints(mask, vec, hypotheses=64, seed=seed)
    assert np.abs(res.means_px - kps).max() < 1.5
    cov = res.covariances_px2
    np.testing.assert_allclose(cov, cov.transpose(0, 2, 1))
    assert np.all(np.linalg.eigvalsh(cov) >= -1e-9)


def test_outlier_pixels_do_not_move_the_keypoint() -> None:
    kps = np.array([[30.0, 40.0]])
    mask, vec = _field(kps, 64, 0.0, 1, radius=20.0)
    rng = np.random.default_rng(2)
    bad = rng.random(mask.shape) < 0.3
    ang = rng.uniform(-np.pi, np.pi, mask.shape)
    vec[0][bad], vec[1][bad] = np.cos(ang[bad]), np.sin(ang[bad])
    res = vote_keypoints(mask, vec, hypotheses=128)
    np.testing.assert_allclose(res.means_px[0], kps[0], atol=0.05)
    assert 0.6 < res.inlier_fraction[0] < 0.8


def test_probability_mask_is_thresholded_at_half() -> None:
    kps = np.array([[20.0, 30.0]])
    mask, vec = _field(kps, 64, 0.0, 4, radius=15.0)
    prob = np.where(mask, 0.9, 0.2).astype(np.float32)
    a = vote_keypoints(prob, vec)
    b = vote_keypoints(mask, vec)
    np.testing.assert_array_equal(a.votes, b.votes)
    np.testing.assert_allclose(a.means_px, b.means_px)


def test_deterministic_and_max_pixels() -> None:
    kps = np.array([[10.0, 12.0], [50.0, 40.0]])
    mask, vec = _field(kps, 64, 0.05, 3, radius=20.0)
    a = vote_keypoints(mask, vec, seed=5, max_pixels=200)
    b = vote_keypoints(mask, vec, seed=5, max_pixels=200)
    np.testing.assert_array_equal(a.means_px, b.means_px)
    assert a.votes.max() <= 200


def test_errors() -> None:
    mask = np.zeros((16, 16), bool)
    vec = np.ones((4, 16, 16), np.float32)
    with pytest.raises(DegenerateInput):
        vote_keypoints(mask, vec)
    mask[5, 5:8] = True
    with pytest.raises(DegenerateInput):
        vote_keypoints(mask, vec, min_pixels=10)
    with pytest.raises(ShapeError):
        vote_keypoints(mask, vec[:3])
    with pytest.raises(ShapeError):
        vote_keypoints(mask, vec[:, :8])
    mask[:] = True
    with pytest.raises(DegenerateInput):  # all vectors parallel: no line intersects another
        vote_keypoints(mask, vec)
