from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from service.errors import DegenerateInput, ShapeError
from service.geometry.transforms import (
    as_rotation,
    box_keypoints_mm,
    compose_poses,
    cuboid_corners_mm,
    invert_pose,
    matrix_from_quat_xyzw,
    project_points,
    project_points_unchecked,
    quat_xyzw_from_matrix,
    rotation_angle_deg,
)
from tests.geometry.conftest import APE_BOX_MM, K_LMO


def test_project_points_matches_opencv() -> None:
    rng = np.random.default_rng(0)
    P = rng.uniform(-50, 50, (20, 3))
    rvec, t = np.array([0.3, -0.2, 0.1]), np.array([5.0, -10.0, 650.0])
    R = cv2.Rodrigues(rvec)[0]
    ref = cv2.projectPoints(P, rvec, t, K_LMO, None)[0].reshape(-1, 2)
    np.testing.assert_allclose(project_points(P, R, t, K_LMO), ref, atol=1e-9)


def test_unchecked_projection_is_the_checked_one() -> None:
    """The pipeline's projection without the input checks gives the same numbers, bit for bit."""
    rng = np.random.default_rng(1)
    P = rng.uniform(-50, 50, (9, 3))
    R, t = Rotation.random(random_state=1).as_matrix(), np.array([5.0, -10.0, 650.0])
    np.testing.assert_array_equal(
        project_points_unchecked(P, R, t, K_LMO), project_points(P, R, t, K_LMO)
    )


def test_as_rotation_tolerance_and_reflections() -> None:
    """Within 1e-3 of orthonormal is a rotation; beyond, or with det < 0, DegenerateInput."""
    R = Rotation.random(random_state=2).as_matrix()
    as_rotation(R * (1.0 + 4e-4))
    with pytest.raises(DegenerateInput, match="not a rotation"):
        as_rotation(R * (1.0 + 6e-4))  # |R^T R - I| = 1.2e-3 on the diagonal
    with pytest.raises(DegenerateInput):
        as_rotation(-R)
    skew = R.copy()
    skew[0, 1] += 2e-3
    with pytest.raises(DegenerateInput):
        as_rotation(skew)


def test_project_points_behind_camera_is_nan() -> None:
    uv = project_points(np.array([[0, 0, 10.0], [0, 0, -10.0]]), np.eye(3), np.zeros(3), K_LMO)
    assert np.all(np.isfinite(uv[0])) and np.all(np.isnan(uv[1]))


def test_project_points_shape_errors() -> None:
    with pytest.raises(ShapeError):
        project_points(np.zeros((4, 2)), np.eye(3), np.zeros(3), K_LMO)
    with pytest.raises(ShapeError):
        project_points(np.zeros((4, 3)), np.eye(2), np.zeros(3), K_LMO)
    with pytest.raises(DegenerateInput):
        project_points(np.zeros((4, 3)), np.eye(3), np.zeros(3), np.zeros((3, 3)))


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 10_000))
def test_quaternion_round_trip_against_scipy(seed: int) -> None:
    rot = Rotation.random(random_state=seed)
    R = rot.as_matrix()
    q = quat_xyzw_from_matrix(R)
    ref = rot.as_quat()
    ref = ref if ref[3] >= 0 else -ref
    assert q[3] >= 0
    np.testing.assert_allclose(q, ref, atol=1e-9)
    np.testing.assert_allclose(matrix_from_quat_xyzw(q), R, atol=1e-12)
    np.testing.assert_allclose(matrix_from_quat_xyzw(-3.0 * q), R, atol=1e-12)


def test_quaternion_of_half_turn_and_identity() -> None:
    np.testing.assert_allclose(quat_xyzw_from_matrix(np.eye(3)), [0, 0, 0, 1])
    q = quat_xyzw_from_matrix(np.diag([1.0, -1.0, -1.0]))
    np.testing.assert_allclose(np.abs(q), [1, 0, 0, 0], atol=1e-12)


def test_quaternion_errors() -> None:
    with pytest.raises(DegenerateInput):
        matrix_from_quat_xyzw([0, 0, 0, 0])
    with pytest.raises(DegenerateInput):
        quat_xyzw_from_matrix(np.diag([1.0, 1.0, -1.0]))  # a reflection
    with pytest.raises(ShapeError):
        matrix_from_quat_xyzw([0, 0, 1])


def test_cuboid_corner_order_x_slowest() -> None:
    c = cuboid_corners_mm(APE_BOX_MM)
    lo = np.array([APE_BOX_MM["min_x"], APE_BOX_MM["min_y"], APE_BOX_MM["min_z"]])
    hi = lo + np.array([APE_BOX_MM["size_x"], APE_BOX_MM["size_y"], APE_BOX_MM["size_z"]])
    np.testing.assert_allclose(c[0], lo)
    np.testing.assert_allclose(c[1], [lo[0], lo[1], hi[2]])
    np.testing.assert_allclose(c[2], [lo[0], hi[1], lo[2]])
    np.testing.assert_allclose(c[4], [hi[0], lo[1], lo[2]])
    np.testing.assert_allclose(c[7], hi)
    k = box_keypoints_mm(APE_BOX_MM)
    assert k.shape == (9, 3)
    np.testing.assert_allclose(k[8], (lo + hi) / 2)
    np.testing.assert_allclose(k[:8].mean(axis=0), k[8])


def test_box_errors() -> None:
    with pytest.raises(ShapeError):
        cuboid_corners_mm({"min_x": 0.0})
    with pytest.raises(DegenerateInput):
        cuboid_corners_mm({**APE_BOX_MM, "size_y": 0.0})


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 10_000))
def test_compose_invert_round_trip(seed_a: int, seed_b: int) -> None:
    rng = np.random.default_rng(seed_a)
    R_ab, t_ab = Rotation.random(random_state=seed_a).as_matrix(), rng.normal(0, 100, 3)
    R_bc, t_bc = Rotation.random(random_state=seed_b).as_matrix(), rng.normal(0, 100, 3)
    R_ac, t_ac = compose_poses(R_ab, t_ab, R_bc, t_bc)
    x_c = rng.normal(0, 50, 3)
    np.testing.assert_allclose(R_ac @ x_c + t_ac, R_ab @ (R_bc @ x_c + t_bc) + t_ab, atol=1e-9)
    R_inv, t_inv = invert_pose(R_ac, t_ac)
    R_id, t_id = compose_poses(R_ac, t_ac, R_inv, t_inv)
    np.testing.assert_allclose(R_id, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(t_id, 0, atol=1e-9)


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.0, 179.9))
def test_rotation_angle_deg(seed: int, angle: float) -> None:
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    R_a = Rotation.random(random_state=seed).as_matrix()
    R_b = R_a @ Rotation.from_rotvec(np.radians(angle) * axis).as_matrix()
    assert rotation_angle_deg(R_a, R_b) == pytest.approx(angle, abs=1e-6)
    assert rotation_angle_deg(R_a, R_a) == pytest.approx(0.0, abs=1e-9)
