"""The z-buffer visibility of an object's point sample at a pose."""

from __future__ import annotations

import numpy as np

from service.geometry.visibility import visible_points

K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])


def _sphere(n: int, radius: float, seed: int = 0) -> np.ndarray:
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return radius * v / np.linalg.norm(v, axis=1, keepdims=True)


def test_the_half_facing_the_camera_is_seen() -> None:
    pts = _sphere(4000, 50.0)
    t = np.array([0.0, 0.0, 800.0])
    seen = visible_points(pts, np.eye(3), t, K)
    # the camera looks along +z; the coarse cells keep the 3 mm band of each cell's nearest
    # point, so of the sloped flanks only part survives, of the cap facing the camera all
    near, far = pts[:, 2] < -40.0, pts[:, 2] > 15.0
    assert seen[near].mean() > 0.97
    assert seen[far].mean() < 0.03


def test_a_point_hidden_behind_another_in_its_cell_is_dropped() -> None:
    rng = np.random.default_rng(1)
    front = np.column_stack([rng.uniform(-40, 40, 300), rng.uniform(-40, 40, 300), np.zeros(300)])
    hidden = front[:50] + [0.0, 0.0, 30.0]  # straight behind, 30 mm further
    seen = visible_points(np.vstack([front, hidden]), np.eye(3), np.array([0.0, 0.0, 600.0]), K)
    assert seen[:300].all() and not seen[300:].any()
    # within the tolerance, a point counts as the same surface
    close = front[:50] + [0.0, 0.0, 2.0]
    assert visible_points(np.vstack([front, close]), np.eye(3), np.array([0.0, 0.0, 600.0]), K)[
        300:
    ].all()


def test_every_point_when_too_few_are_in_front_or_the_pose_is_not_finite() -> None:
    pts = _sphere(100, 50.0)
    every = np.ones(100, dtype=bool)
    behind = visible_points(pts, np.eye(3), np.array([0.0, 0.0, -500.0]), K)
    np.testing.assert_array_equal(behind, every)
    nan_pose = visible_points(pts, np.eye(3), np.array([np.nan, 0.0, 500.0]), K)
    np.testing.assert_array_equal(nan_pose, every)
    # points a hair in front of the lens fling their projections across ~1e12 px: no grid
    lens = visible_points(pts, np.eye(3), np.array([0.0, 0.0, 50.0 + 1e-6]), K)
    assert lens.dtype == bool and lens.shape == (100,)


def test_read_only_and_fortran_inputs_give_the_same_mask() -> None:
    pts = _sphere(500, 40.0, seed=2)
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    t = np.array([20.0, -10.0, 700.0])
    ref = visible_points(pts, R, t, K)
    ro = pts.copy()
    ro.flags.writeable = False
    np.testing.assert_array_equal(visible_points(ro, np.asfortranarray(R), t, K), ref)
