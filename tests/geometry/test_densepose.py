from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from service.errors import DegenerateInput, ShapeError
from service.geometry.densepose import average_poses, select_best_pose
from service.geometry.transforms import rotation_angle_deg


def test_select_best_pose_takes_the_most_confident() -> None:
    rots = Rotation.random(5, random_state=0)
    t = np.arange(15, dtype=float).reshape(5, 3) / 10
    conf = np.array([0.1, 0.9, 0.3, 0.9, 0.2])
    res = select_best_pose(rots.as_quat(), t, conf)
    assert res.index == 1 and res.confidence == pytest.approx(0.9)
    np.testing.assert_allclose(res.R, rots[1].as_matrix(), atol=1e-12)
    np.testing.assert_allclose(res.t_cam_from_obj_m, t[1])


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 100_000))
def test_average_of_noisy_hypotheses_with_sign_flips(seed: int) -> None:
    """Quaternions with 0.01 noise and random signs (q ~ -q) average to the true rotation within
    0.5 deg; translations with 1 mm noise to within 0.5 mm."""
    rng = np.random.default_rng(seed)
    rot = Rotation.random(random_state=seed)
    q = np.tile(rot.as_quat(), (200, 1)) + rng.normal(0, 0.01, (200, 4))
    q *= rng.choice([-1.0, 1.0], (200, 1))
    t_true = np.array([0.05, -0.02, 0.8])
    t = t_true + rng.normal(0, 0.001, (200, 3))
    res = average_poses(q, t, rng.uniform(0.1, 1.0, 200))
    assert rotation_angle_deg(res.R, rot.as_matrix()) < 0.5
    assert np.linalg.norm(res.t - t_true) < 5e-4


def test_top_k_ignores_low_confidence_outliers() -> None:
    good, bad = (
        Rotation.from_euler("z", 10, degrees=True),
        Rotation.from_euler("x", 120, degrees=True),
    )
    q = np.vstack([np.tile(good.as_quat(), (5, 1)), np.tile(bad.as_quat(), (20, 1))])
    t = np.vstack([np.zeros((5, 3)), np.ones((20, 3))])
    conf = np.r_[np.full(5, 0.9), np.full(20, 0.1)]
    res = average_poses(q, t, conf, top_k=5)
    assert rotation_angle_deg(res.R, good.as_matrix()) < 1e-9
    np.testing.assert_allclose(res.t, 0.0)
    assert res.confidence == pytest.approx(0.9)


def test_errors() -> None:
    with pytest.raises(ShapeError):
        select_best_pose(np.zeros((3, 3)), np.zeros((3, 3)), np.ones(3))
    with pytest.raises(ShapeError):
        average_poses(np.ones((3, 4)), np.zeros((2, 3)), np.ones(3))
    with pytest.raises(DegenerateInput):
        select_best_pose(np.zeros((3, 4)), np.zeros((3, 3)), np.ones(3))
    with pytest.raises(DegenerateInput):
        average_poses(np.full((3, 4), np.nan), np.zeros((3, 3)), np.ones(3))
    with pytest.raises(ShapeError):
        average_poses(np.ones((3, 4)), np.zeros((3, 3)), np.ones(3), top_k=0)
