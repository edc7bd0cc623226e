from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from service.errors import DegenerateInput, ShapeError, SolverFailed
from service.geometry.rigid import fit_rigid_ransac, kabsch, umeyama
from service.geometry.transforms import rotation_angle_deg


def _scene(
    seed: int, n: int, noise: float = 0.0
) -> tuple[np.random.Generator, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    t = rng.uniform(-100, 100, 3) + [0, 0, 700]
    src = rng.uniform(-60, 60, (n, 3))
    dst = src @ R.T + t + rng.normal(0, noise, (n, 3))
    return rng, R, t, src, dst


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 100_000), st.integers(3, 40))
def test_kabsch_noise_free_round_trip(seed: int, n: int) -> None:
    _, R, t, src, dst = _scene(seed, n)
    fit = kabsch(src, dst)
    np.testing.assert_allclose(fit.R, R, atol=1e-6)
    np.testing.assert_allclose(fit.t, t, atol=1e-6)
    assert fit.scale == 1.0 and fit.rmse < 1e-6 and fit.num_inliers == n


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 100_000))
def test_kabsch_matches_scipy_align_vectors(seed: int) -> None:
    rng, _, _, src, dst = _scene(seed, 15, noise=2.0)
    w = rng.uniform(0.1, 1.0, 15)
    fit = kabsch(src, dst, weights=w)
    # align_vectors rotates b onto a; on centred sets the weighted optimum is the same rotation
    mu_s = w @ src / w.sum()
    mu_d = w @ dst / w.sum()
    ref, _ = Rotation.align_vectors(dst - mu_d, src - mu_s, weights=w)
    assert rotation_angle_deg(fit.R, ref.as_matrix()) < 1e-6
    np.testing.assert_allclose(fit.t, mu_d - fit.R @ mu_s, atol=1e-9)


def test_kabsch_reflection_safe_on_planar_points() -> None:
    _, R, t, src, _ = _scene(3, 10)
    src[:, 2] = 0.0  # planar: the SVD may prefer a reflection
    dst = src @ R.T + t
    fit = kabsch(src, dst)
    assert np.linalg.det(fit.R) > 0
    np.testing.assert_allclose(fit.R, R, atol=1e-6)


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 100_000), st.floats(0.01, 100.0))
def test_umeyama_recovers_scale(seed: int, scale: float) -> None:
    _, R, t, src, _ = _scene(seed, 20)
    dst = scale * src @ R.T + t
    fit = umeyama(src, dst)
    assert fit.scale == pytest.approx(scale, rel=1e-9)
    np.testing.assert_allclose(fit.R, R, atol=1e-6)
    np.testing.assert_allclose(fit.t, t, atol=1e-6 * max(1.0, scale))
    rigid = umeyama(src, dst, with_scale=False)
    assert rigid.scale == 1.0


def test_degenerate_inputs() -> None:
    line = np.outer(np.arange(5.0), [1.0, 0.5, 0.2])
    with pytest.raises(DegenerateInput):
        kabsch(line, line + 1)
    with pytest.raises(DegenerateInput):
        kabsch(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(DegenerateInput):
        kabsch(np.eye(3), np.eye(3), weights=[1, 0, 0])
    with pytest.raises(ShapeError):
        kabsch(np.zeros((4, 3)), np.zeros((5, 3)))
    with pytest.raises(ShapeError):
        kabsch(np.full((4, 3), np.nan), np.zeros((4, 3)))
    with pytest.raises(DegenerateInput):
        fit_rigid_ransac(line, line, inlier_threshold=1.0)


def test_ransac_30pct_outliers() -> None:
    """500 points, 1 mm noise, 30 % gross outliers: rotation < 0.5 deg, translation < 1 mm,
    and the inlier set is recovered."""
    rng, R, t, src, dst = _scene(11, 500, noise=1.0)
    out = rng.random(500) < 0.3
    dst[out] += rng.uniform(-200, 200, (out.sum(), 3))
    fit = fit_rigid_ransac(src, dst, inlier_threshold=5.0)
    assert rotation_angle_deg(fit.R, R) < 0.5
    assert np.linalg.norm(fit.t - t) < 1.0
    assert (fit.inlier_mask == ~out).mean() > 0.98


def test_ransac_with_scale_and_weights_is_deterministic() -> None:
    rng, R, t, src, _ = _scene(5, 60)
    dst = 0.5 * src @ R.T + t
    dst[:15] += 100.0
    w = rng.uniform(0.5, 1.0, 60)
    a = fit_rigid_ransac(src, dst, inlier_threshold=1.0, with_scale=True, weights=w, seed=3)
    b = fit_rigid_ransac(src, dst, inlier_threshold=1.0, with_scale=True, weights=w, seed=3)
    assert a.scale == pytest.approx(0.5, rel=1e-9)
    np.testing.assert_array_equal(a.inlier_mask, b.inlier_mask)
    assert not a.inlier_mask[:15].any() and a.num_inliers == 45


def test_ransac_no_consensus() -> None:
    rng = np.random.default_rng(0)
    src, dst = rng.normal(0, 100, (30, 3)), rng.normal(0, 100, (30, 3))
    with pytest.raises(SolverFailed):
        fit_rigid_ransac(src, dst, inlier_threshold=1e-6, iterations=20)
