from __future__ import annotations

import numpy as np
import pytest

from service.errors import DegenerateInput, DepthError, ShapeError
from service.geometry.backproject import (
    backproject_depth,
    backproject_depth_with_pixels,
    sample_indices,
    sample_points,
)
from service.geometry.transforms import project_points
from tests.geometry.conftest import K_LMO


def _depth(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    d = rng.integers(400, 1200, (48, 64)).astype(np.uint16)
    d[rng.random(d.shape) < 0.2] = 0
    return d


def test_round_trip_reprojects_to_the_pixels() -> None:
    d = _depth()
    pts_m, uv = backproject_depth_with_pixels(d, K_LMO, 0.1)
    assert pts_m.dtype == np.float32 and uv.dtype == np.int32
    assert pts_m.shape[0] == np.count_nonzero(d)
    # depth unit 0.1 mm -> metres
    np.testing.assert_allclose(pts_m[:, 2], d[uv[:, 1], uv[:, 0]] * 0.1 / 1000.0, rtol=1e-6)
    reproj = project_points(pts_m.astype(np.float64) * 1000.0, np.eye(3), np.zeros(3), K_LMO)
    np.testing.assert_allclose(reproj, uv, atol=1e-3)


def test_float_depth_skips_nan_zero_negative() -> None:
    d = np.full((4, 5), 500.0, dtype=np.float32)
    d[0, 0], d[1, 1], d[2, 2] = np.nan, 0.0, -3.0
    pts = backproject_depth(d, K_LMO, 1.0)
    assert pts.shape == (17, 3)
    np.testing.assert_allclose(pts[:, 2], 0.5)


def test_box_is_clipped_and_mask_applies() -> None:
    d = _depth()
    _, uv = backproject_depth_with_pixels(d, K_LMO, 1.0, box_xyxy=(-10, 5, 20.2, 1000))
    assert uv[:, 0].min() >= 0 and uv[:, 0].max() <= 20 and uv[:, 1].min() >= 5
    mask = np.zeros(d.shape, dtype=bool)
    mask[10:20, 30:40] = True
    _, uv = backproject_depth_with_pixels(d, K_LMO, 1.0, mask=mask)
    assert mask[uv[:, 1], uv[:, 0]].all()
    assert uv.shape[0] == np.count_nonzero(d[mask])
    empty = backproject_depth(d, K_LMO, 1.0, box_xyxy=(100, 100, 200, 200))
    assert empty.shape == (0, 3)


def test_skewed_intrinsics() -> None:
    K = K_LMO.copy()
    K[0, 1] = 3.0
    d = _depth(1)
    pts, uv = backproject_depth_with_pixels(d, K, 1.0)
    reproj = project_points(pts.astype(np.float64) * 1000.0, np.eye(3), np.zeros(3), K)
    np.testing.assert_allclose(reproj, uv, atol=1e-3)


def test_depth_errors() -> None:
    with pytest.raises(DepthError):
        backproject_depth(np.zeros((4, 4, 1), np.uint16), K_LMO, 1.0)
    with pytest.raises(DepthError):
        backproject_depth(np.zeros((4, 4), np.int32), K_LMO, 1.0)
    with pytest.raises(DepthError):
        backproject_depth(np.zeros((4, 4), np.uint16), K_LMO, 0.0)
    with pytest.raises(DepthError):
        backproject_depth(np.zeros((4, 4), np.uint16), K_LMO, 1.0, mask=np.ones((3, 3), bool))
    with pytest.raises(ShapeError):
        backproject_depth(np.zeros((4, 4), np.uint16), K_LMO, 1.0, box_xyxy=(0, 0, 1))


def test_sample_points_deterministic_with_and_without_repeats() -> None:
    pts = np.arange(30, dtype=np.float32).reshape(10, 3)
    a = sample_points(pts, 4, seed=1)
    assert a.shape == (4, 3) and len({tuple(r) for r in a}) == 4
    np.testing.assert_array_equal(a, sample_points(pts, 4, seed=1))
    b = sample_points(pts, 25, seed=1)
    assert b.shape == (25, 3) and b.dtype == np.float32
    assert {tuple(r) for r in b} == {tuple(r) for r in pts}  # every point at least once
    with pytest.raises(DegenerateInput):
        sample_points(np.zeros((0, 3)), 5)
    with pytest.raises(ShapeError):
        sample_points(pts, 0)


def test_sample_points_takes_the_rows_of_sample_indices() -> None:
    """``sample_points`` is unchanged by its ``sample_indices`` split: the same rows as before
    (pinned), and the rows ``sample_indices`` gives, so pixels can be sampled alike."""
    pts = np.arange(30, dtype=np.float32).reshape(10, 3)
    pinned = {
        (4, 1): [3, 4, 6, 9],
        (4, 0): [2, 4, 5, 7],
        (13, 1): [0, 1, 2, 3, 4, 4, 5, 5, 6, 7, 7, 8, 9],
    }
    for (n, seed), rows in pinned.items():
        idx = sample_indices(len(pts), n, seed=seed)
        assert idx.tolist() == rows
        assert sample_points(pts, n, seed=seed).tobytes() == pts[rows].tobytes()
    rng = np.random.default_rng(4)
    big = rng.standard_normal((5000, 3))
    for n in (1, 128, 4999, 5000, 6000):
        np.testing.assert_array_equal(sample_points(big, n), big[sample_indices(len(big), n)])
    with pytest.raises(DegenerateInput):
        sample_indices(0, 5)
    with pytest.raises(ShapeError):
        sample_indices(10, 0)


def test_large_image_matches_a_direct_reference() -> None:
    """An image spanning several internal row bands, against a plain np.nonzero reference."""
    rng = np.random.default_rng(3)
    d = rng.integers(300, 2000, (300, 200)).astype(np.uint16)
    d[rng.random(d.shape) < 0.3] = 0
    d[100:140] = 0  # whole bands without depth
    mask = rng.random(d.shape) < 0.8
    pts, uv = backproject_depth_with_pixels(d, K_LMO, 0.5, mask=mask, box_xyxy=(7, 3, 190, 290))
    vv, uu = np.nonzero((d > 0) & mask)
    keep = (uu >= 7) & (uu < 190) & (vv >= 3) & (vv < 290)
    uu, vv = uu[keep], vv[keep]
    z = d[vv, uu] * 0.5 / 1000.0
    ref = np.stack(
        [(uu - K_LMO[0, 2]) / K_LMO[0, 0] * z, (vv - K_LMO[1, 2]) / K_LMO[1, 1] * z, z], 1
    )
    np.testing.assert_array_equal(uv, np.stack([uu, vv], 1))
    np.testing.assert_allclose(pts, ref, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("skew", [0.0, 2.5])
def test_full_frame_points_equal_those_with_pixels(skew: float) -> None:
    """``backproject_depth`` skips the pixel coordinates; its points are exactly those of
    ``backproject_depth_with_pixels`` (and a direct reference), over many row bands."""
    rng = np.random.default_rng(5)
    d = rng.integers(300, 2000, (480, 640)).astype(np.uint16)
    d[rng.random(d.shape) < 0.25] = 0
    d[200:260] = 0
    mask = rng.random(d.shape) < 0.9
    K = K_LMO.copy()
    K[0, 1] = skew
    pts = backproject_depth(d, K, 1.0, mask=mask)
    ref, uv = backproject_depth_with_pixels(d, K, 1.0, mask=mask)
    assert pts.dtype == np.float32 and pts.flags.c_contiguous
    np.testing.assert_array_equal(pts, ref)
    vv, uu = np.nonzero((d > 0) & mask)
    np.testing.assert_array_equal(uv, np.stack([uu, vv], 1))
    z = d[vv, uu] / 1000.0
    y = (vv - K[1, 2]) / K[1, 1]
    x = (uu - K[0, 2] - skew * y) / K[0, 0]
    np.testing.assert_allclose(pts, np.stack([x * z, y * z, z], 1), rtol=1e-5, atol=1e-6)
