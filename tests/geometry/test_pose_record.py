"""The compiled pose record (quaternion, projected box, finiteness) against numpy references."""

from __future__ import annotations

import numpy as np
import pytest

from service.geometry.pose_record import pose_numbers, project, quat_xyzw
from service.geometry.transforms import matrix_from_quat_xyzw

K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])


def _rotations(n: int, seed: int = 0) -> list[np.ndarray]:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    out = [matrix_from_quat_xyzw(v) for v in q]
    # each branch of Shepperd's method: trace largest, then each diagonal entry largest
    return (
        out
        + [np.eye(3), np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0])]
        + [np.diag([-1.0, -1.0, 1.0])]
    )


def _project_ref(P: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    X = P @ R.T + t
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (X @ K[:2].T) / X[:, 2:3]
    uv[X[:, 2] <= 0] = np.nan
    return uv


def test_quaternion_is_the_unit_one_with_w_non_negative_that_gives_the_matrix() -> None:
    for R in _rotations(500):
        q = quat_xyzw(R)
        assert q[3] >= 0
        assert abs(np.linalg.norm(q) - 1.0) < 1e-15
        np.testing.assert_allclose(matrix_from_quat_xyzw(q), R, atol=1e-12)


def test_projection_matches_numpy_and_marks_points_behind_the_camera() -> None:
    rng = np.random.default_rng(1)
    for R in _rotations(200, seed=1):
        P = rng.normal(size=(9, 3)) * 60.0
        t = np.array([rng.normal() * 100.0, rng.normal() * 100.0, rng.uniform(-80.0, 900.0)])
        got, ref = project(P, R, t, K), _project_ref(P, R, t)
        assert np.array_equal(np.isnan(got), np.isnan(ref))
        np.testing.assert_allclose(got, ref, rtol=1e-10, equal_nan=True)


def test_pose_numbers_flag_any_non_finite_number() -> None:
    box = np.random.default_rng(2).normal(size=(9, 3)) * 40.0
    R, t = _rotations(1)[0], np.array([5.0, -3.0, 700.0])
    q, uv, finite = pose_numbers(box, R, t, K)
    assert finite
    np.testing.assert_array_equal(q, quat_xyzw(R))
    np.testing.assert_array_equal(uv, project(box, R, t, K))
    assert not pose_numbers(box, R, np.array([0.0, 0.0, 20.0]), K)[2]  # box behind the camera
    bad_R = R.copy()
    bad_R[1, 2] = np.nan
    assert not pose_numbers(box, bad_R, t, K)[2]
    assert np.isnan(quat_xyzw(bad_R)).all()
    assert not pose_numbers(box, R, np.array([np.inf, 0.0, 700.0]), K)[2]


@pytest.mark.parametrize("variant", ["transposed", "read_only", "float32"])
def test_any_layout_gives_the_same_numbers(variant: str) -> None:
    box = np.random.default_rng(3).normal(size=(9, 3)) * 40.0
    R, t = _rotations(1, seed=3)[0], np.array([1.0, 2.0, 600.0])
    ref = pose_numbers(box, R, t, K)
    if variant == "transposed":
        R2 = np.asfortranarray(R)
        box2 = np.asfortranarray(box)
    elif variant == "read_only":
        R2, box2 = R.copy(), box.copy()
        R2.flags.writeable = box2.flags.writeable = False
    else:
        R2, box2 = R.astype(np.float32).astype(np.float64), box
        ref = pose_numbers(box, R2, t, K)
        R2 = R2.astype(np.float32)
    got = pose_numbers(box2, R2, t, K)
    np.testing.assert_array_equal(got[0], ref[0])
    np.testing.assert_array_equal(got[1], ref[1])
    assert got[2] == ref[2]
