"""Tests of service.eval.render_depth against analytic depth maps."""

from __future__ import annotations

import numpy as np
import pytest

from service.errors import ShapeError
from service.eval.render_depth import render_depth
from tests.eval.synthetic_bop import box_mesh

K = np.array([[100.0, 0.0, 31.5], [0.0, 100.0, 23.5], [0.0, 0.0, 1.0]])
W, H = 64, 48


def quad(z_of_xy, half: float = 1000.0) -> tuple[np.ndarray, np.ndarray]:
    """A square of side 2 half in camera x, y, with z given per corner; two triangles."""
    xy = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    v = np.array([[x, y, z_of_xy(x, y)] for x, y in xy])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def test_fronto_parallel_plane_is_constant() -> None:
    v, f = quad(lambda x, y: 500.0)
    d = render_depth(v, f, K, np.eye(3), np.zeros(3), W, H)
    assert d.dtype == np.float32 and d.shape == (H, W)
    np.testing.assert_allclose(d, 500.0, rtol=1e-6)


def test_tilted_plane_matches_ray_intersection() -> None:
    # Plane z = 600 + 0.3 x: along the ray (x', y', 1) z, z = 600 / (1 - 0.3 x').
    v, f = quad(lambda x, y: 600.0 + 0.3 * x)
    d = render_depth(v, f, K, np.eye(3), np.zeros(3), W, H)
    xp = (np.arange(W) - K[0, 2]) / K[0, 0]
    expected = np.tile(600.0 / (1.0 - 0.3 * xp), (H, 1))
    np.testing.assert_allclose(d, expected, rtol=1e-5)


def test_box_front_face_wins_and_silhouette_is_exact() -> None:
    v, f = box_mesh()  # 60 x 40 x 20 mm, front face at z = t_z - 10
    d = render_depth(v, f, K, np.eye(3), np.array([0.0, 0.0, 400.0]), W, H)
    covered = d > 0
    np.testing.assert_allclose(d[covered], 390.0, rtol=1e-6)
    # The front face spans u in cx +- 100 * 30 / 390 (7.69 px) and v in cy +- 100 * 20 / 390; the
    # back face (smaller) lies inside it. Pixel centres inside: 16 columns, 10 rows.
    assert covered.sum() == 16 * 10
    cols = np.nonzero(covered.any(axis=0))[0]
    assert (cols.min(), cols.max()) == (24, 39)


def test_nearest_of_two_overlapping_surfaces() -> None:
    v1, f1 = quad(lambda x, y: 800.0)
    v2, f2 = quad(lambda x, y: 700.0, half=50.0)
    v = np.vstack([v1, v2])
    f = np.vstack([f1, f2 + 4])
    d = render_depth(v, f, K, np.eye(3), np.zeros(3), W, H)
    assert d.max() == pytest.approx(800.0)
    assert d.min() == pytest.approx(700.0)
    # The near square covers |u - cx| <= 100 * 50 / 700 = 7.1 px.
    assert d[23, 31] == pytest.approx(700.0)
    assert d[23, 20] == pytest.approx(800.0)


def test_object_behind_camera_or_outside_image_renders_nothing() -> None:
    v, f = box_mesh()
    assert not render_depth(v, f, K, np.eye(3), [0, 0, -400.0], W, H).any()
    assert not render_depth(v, f, K, np.eye(3), [5000.0, 0, 400.0], W, H).any()


def test_rotation_and_translation_are_applied() -> None:
    v, f = box_mesh()
    R = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # 90 deg about x: the 40 mm side faces z
    d = render_depth(v, f, K, R, [0, 0, 400.0], W, H)
    np.testing.assert_allclose(d[d > 0], 380.0, rtol=1e-6)


def test_bad_inputs() -> None:
    v, f = box_mesh()
    with pytest.raises(ShapeError):
        render_depth(v, f[:, :2], K, np.eye(3), [0, 0, 400.0], W, H)
    with pytest.raises(ShapeError):
        render_depth(v, f + 100, K, np.eye(3), [0, 0, 400.0], W, H)
    with pytest.raises(ShapeError):
        render_depth(v, f, K, np.eye(3), [0, 0, 400.0], 0, H)
