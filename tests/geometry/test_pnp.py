from __future__ import annotations

import contextlib

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from service.errors import DegenerateInput, GeometryError, ShapeError, SolverFailed
from service.geometry import pnp as pnp_module
from service.geometry.pnp import solve_pnp_ransac, solve_pnp_uncertainty
from service.geometry.transforms import box_keypoints_mm, rotation_angle_deg
from service.testing.keypoints import keypoint_model_output
from tests.geometry.conftest import APE_BOX_MM, K_LMO, project, random_pose

KP = box_keypoints_mm(APE_BOX_MM)


def test_noise_free_box_keypoints_recovered_to_1e6() -> None:
    R, t = random_pose(1)
    res = solve_pnp_ransac(KP, project(KP, R, t, K_LMO), K_LMO)
    assert res.num_inliers == 9 and res.inlier_mask.all()
    np.testing.assert_allclose(res.R_cam_from_obj, R, atol=1e-6)
    np.testing.assert_allclose(res.t_cam_from_obj_mm, t, atol=1e-6 * 600)
    assert res.reprojection_error_px < 1e-6


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 100_000), st.floats(300.0, 1500.0), st.floats(400.0, 1200.0))
def test_property_noise_free_random_scenes(seed: int, distance: float, focal: float) -> None:
    rng = np.random.default_rng(seed)
    P = rng.uniform(-60, 60, (12, 3))
    R, t = random_pose(seed, distance)
    K = np.array([[focal, 0, 320.0], [0, focal * 1.01, 240.0], [0, 0, 1]])
    res = solve_pnp_ransac(P, project(P, R, t, K), K)
    assert rotation_angle_deg(res.R_cam_from_obj, R) < 1e-4
    np.testing.assert_allclose(res.t_cam_from_obj_mm, t, atol=1e-4 * distance)


def test_noise_and_30pct_outliers_within_tolerance() -> None:
    """1 px Gaussian noise on 40 points, 30 % of them moved 20-80 px: rotation < 1 deg,
    translation < 1 % of the distance, and the outliers are found."""
    rng = np.random.default_rng(7)
    P = rng.uniform(-60, 60, (40, 3))
    R, t = random_pose(7, 700.0)
    uv = project(P, R, t, K_LMO) + rng.normal(0, 1.0, (40, 2))
    out = np.zeros(40, dtype=bool)
    out[rng.choice(40, 12, replace=False)] = True
    direction = rng.normal(size=(12, 2))
    uv[out] += (
        direction / np.linalg.norm(direction, axis=1, keepdims=True) * rng.uniform(20, 80, (12, 1))
    )
    res = solve_pnp_ransac(P, uv, K_LMO, reprojection_px=5.0)
    assert rotation_angle_deg(res.R_cam_from_obj, R) < 1.0
    assert np.linalg.norm(res.t_cam_from_obj_mm - t) < 0.01 * 700.0
    assert not (res.inlier_mask & out).any()
    assert res.num_inliers >= 25


def test_matches_opencv_on_clean_noisy_data() -> None:
    """Unweighted, no outliers: our LM reaches the same optimum as OpenCV's iterative solver."""
    rng = np.random.default_rng(3)
    R, t = random_pose(3)
    uv = project(KP, R, t, K_LMO) + rng.normal(0, 0.5, (9, 2))
    res = solve_pnp_ransac(KP, uv, K_LMO)
    ok, rvec, tvec = cv2.solvePnP(KP, uv, K_LMO, None, flags=cv2.SOLVEPNP_ITERATIVE)
    assert ok
    assert rotation_angle_deg(res.R_cam_from_obj, cv2.Rodrigues(rvec)[0]) < 1e-3
    np.testing.assert_allclose(res.t_cam_from_obj_mm, tvec.ravel(), atol=1e-2)


def test_weights_pull_towards_trusted_points() -> None:
    """A keypoint shifted 6 px (inside the threshold) matters less with a low weight."""
    R, t = random_pose(11)
    uv = project(KP, R, t, K_LMO)
    uv[0] += 6.0
    plain = solve_pnp_ransac(KP, uv, K_LMO)
    w = np.ones(9)
    w[0] = 1e-3
    weighted = solve_pnp_ransac(KP, uv, K_LMO, weights=w)
    assert rotation_angle_deg(weighted.R_cam_from_obj, R) < rotation_angle_deg(
        plain.R_cam_from_obj, R
    )


def test_float32_and_strided_inputs() -> None:
    R, t = random_pose(6)
    wide = np.zeros((9, 4))
    wide[:, :2] = project(KP, R, t, K_LMO)
    res = solve_pnp_ransac(KP.astype(np.float32), wide[:, :2], K_LMO.astype(np.float32))
    assert rotation_angle_deg(res.R_cam_from_obj, R) < 1e-3


def test_zero_weight_and_nan_points_are_unused() -> None:
    R, t = random_pose(5)
    uv = project(KP, R, t, K_LMO)
    uv[2] = np.nan
    w = np.ones(9)
    w[4] = 0.0
    res = solve_pnp_ransac(KP, uv, K_LMO, weights=w)
    assert not res.inlier_mask[2] and not res.inlier_mask[4]
    assert res.num_inliers == 7
    np.testing.assert_allclose(res.R_cam_from_obj, R, atol=1e-6)


def test_deterministic_for_a_seed() -> None:
    rng = np.random.default_rng(2)
    R, t = random_pose(2)
    uv = project(KP, R, t, K_LMO) + rng.normal(0, 1, (9, 2))
    uv[:2] += 50
    a = solve_pnp_ransac(KP, uv, K_LMO, seed=4)
    b = solve_pnp_ransac(KP, uv, K_LMO, seed=4)
    np.testing.assert_array_equal(a.R_cam_from_obj, b.R_cam_from_obj)
    np.testing.assert_array_equal(a.inlier_mask, b.inlier_mask)


def test_degenerate_inputs_raise_typed_errors() -> None:
    R, t = random_pose(0)
    uv = project(KP, R, t, K_LMO)
    with pytest.raises(DegenerateInput):
        solve_pnp_ransac(KP[:3], uv[:3], K_LMO)
    w = np.zeros(9)
    w[:3] = 1
    with pytest.raises(DegenerateInput):
        solve_pnp_ransac(KP, uv, K_LMO, weights=w)
    line = np.outer(np.arange(6.0), [1.0, 2.0, 3.0])
    with pytest.raises(DegenerateInput):
        solve_pnp_ransac(line, project(line, R, t, K_LMO), K_LMO)
    with pytest.raises(DegenerateInput):
        solve_pnp_ransac(KP, np.full((9, 2), 100.0), K_LMO)
    with pytest.raises(ShapeError):
        solve_pnp_ransac(KP, uv[:8], K_LMO)
    with pytest.raises(ShapeError):
        solve_pnp_ransac(KP, uv, K_LMO, weights=-np.ones(9))
    with pytest.raises(DegenerateInput):
        solve_pnp_ransac(KP, uv, np.eye(3) * 0)


def test_no_consensus_raises_solver_failed() -> None:
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 640, (9, 2))
    with pytest.raises(SolverFailed):
        solve_pnp_ransac(KP, uv, K_LMO, reprojection_px=0.5, min_inliers=9)


def test_uncertainty_pnp_downweights_the_uncertain_keypoint() -> None:
    """Keypoint 0 is off by 10 px along x but its covariance says sigma_x = 20 px: the
    Mahalanobis fit recovers the pose much better than the plain one."""
    rng = np.random.default_rng(9)
    R, t = random_pose(9)
    uv = project(KP, R, t, K_LMO) + rng.normal(0, 0.3, (9, 2))
    uv[0, 0] += 10.0
    cov = np.tile(np.eye(2) * 0.09, (9, 1, 1))
    cov[0] = np.diag([400.0, 0.09])
    res = solve_pnp_uncertainty(KP, uv, cov, K_LMO, reprojection_px=20.0)
    plain = solve_pnp_ransac(KP, uv, K_LMO, reprojection_px=20.0)
    assert res.num_inliers == 9
    assert rotation_angle_deg(res.R_cam_from_obj, R) < 0.5 * rotation_angle_deg(
        plain.R_cam_from_obj, R
    )
    assert rotation_angle_deg(res.R_cam_from_obj, R) < 0.2


def test_uncertainty_pnp_with_init_and_bad_covariances() -> None:
    R, t = random_pose(4)
    uv = project(KP, R, t, K_LMO)
    cov = np.tile(np.eye(2), (9, 1, 1))
    cov[3] = -np.eye(2)  # not positive definite: unused
    init = solve_pnp_ransac(KP, uv, K_LMO)
    res = solve_pnp_uncertainty(KP, uv, cov, K_LMO, init=init)
    assert not res.inlier_mask[3] and res.num_inliers == 8
    np.testing.assert_allclose(res.R_cam_from_obj, R, atol=1e-6)
    with pytest.raises(ShapeError):
        solve_pnp_uncertainty(KP, uv, cov[:, :1], K_LMO)
    with pytest.raises(DegenerateInput):
        solve_pnp_uncertainty(KP, uv, -cov, K_LMO, init=init)


def _realistic_keypoints(
    seed: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """9 box keypoints as a keypoint model gives them: 2 px noise on 7, the other 2 moved
    20-60 px, with confidences 0.6-1.0 on the 7 and 0.1-0.4 on the 2."""
    rng = np.random.default_rng(seed)
    R, t = random_pose(seed, 650.0)
    uv, w, out = keypoint_model_output(project(KP, R, t, K_LMO), rng)
    return R, t, uv, w, out


@pytest.mark.parametrize("seed", range(8))
def test_confident_keypoints_seed_the_solve(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """Two gross outliers with low confidence: the top-confidence seed finds the 7 inliers
    without a single RANSAC sample, and the answer is the one full RANSAC gives."""
    R, t, uv, w, out = _realistic_keypoints(seed)
    full = solve_pnp_ransac(KP, uv, K_LMO, weights=w, seed_accept_ratio=2.0)

    def no_sampling(*args: object) -> None:
        raise AssertionError("RANSAC sampled minimal sets")

    monkeypatch.setattr(pnp_module, "p3p_chunk_best", no_sampling)
    res = solve_pnp_ransac(KP, uv, K_LMO, weights=w)
    assert not res.inlier_mask[out].any() and res.num_inliers == 7
    np.testing.assert_array_equal(res.inlier_mask, full.inlier_mask)
    assert rotation_angle_deg(res.R_cam_from_obj, full.R_cam_from_obj) < 1e-3
    assert rotation_angle_deg(res.R_cam_from_obj, R) < 6.0  # 2 px noise on 7 box corners
    assert np.linalg.norm(res.t_cam_from_obj_mm - t) < 0.05 * 650.0


def test_ransac_with_three_point_samples_finds_the_inliers() -> None:
    """Uninformative confidences and 3 outliers of 9: the seeds do not reach the acceptance
    ratio, and RANSAC (AP3P samples, local optimisation) finds the 6 inliers."""
    rng = np.random.default_rng(21)
    R, t = random_pose(21, 650.0)
    uv = project(KP, R, t, K_LMO) + rng.normal(0, 1.0, (9, 2))
    out = np.array([1, 4, 6])
    uv[out] += [[40.0, -25.0], [-30.0, 35.0], [25.0, 30.0]]
    res = solve_pnp_ransac(KP, uv, K_LMO, weights=np.full(9, 0.5), reprojection_px=6.0)
    assert res.num_inliers == 6 and not res.inlier_mask[out].any()
    assert rotation_angle_deg(res.R_cam_from_obj, R) < 3.0


def test_skewed_camera_is_exact() -> None:
    """OpenCV's solvers and projectPoints ignore K[0, 1]; the solve must not."""
    R, t = random_pose(13)
    K = K_LMO.copy()
    K[0, 1] = 4.0
    rng = np.random.default_rng(13)
    P = rng.uniform(-60, 60, (12, 3))
    res = solve_pnp_ransac(P, project(P, R, t, K), K)
    assert res.num_inliers == 12 and res.reprojection_error_px < 1e-6
    np.testing.assert_allclose(res.R_cam_from_obj, R, atol=1e-7)
    np.testing.assert_allclose(res.t_cam_from_obj_mm, t, atol=1e-5)


def test_refined_pose_is_a_weighted_least_squares_optimum() -> None:
    """At the refined pose the weighted reprojection error is stationary: no small rotation or
    translation of the pose lowers it (cross-check of the LM against a direct evaluation)."""
    R, t, uv, w, out = _realistic_keypoints(3)
    res = solve_pnp_ransac(KP, uv, K_LMO, weights=w)
    m = res.inlier_mask

    def cost(R_: np.ndarray, t_: np.ndarray) -> float:
        e = project(KP[m], R_, t_, K_LMO) - uv[m]
        return float((w[m] * (e * e).sum(axis=1)).sum())

    best = cost(res.R_cam_from_obj, res.t_cam_from_obj_mm)
    for axis in np.eye(3):
        for sign in (-1.0, 1.0):
            dR = cv2.Rodrigues(sign * 1e-4 * axis)[0]
            assert cost(dR @ res.R_cam_from_obj, res.t_cam_from_obj_mm) > best
            assert cost(res.R_cam_from_obj, res.t_cam_from_obj_mm + sign * 0.01 * axis) > best


@pytest.mark.parametrize("outliers", [0, 2])
def test_coplanar_points_solve_through_sqpnp(outliers: int) -> None:
    """POSIT (the seed) needs non-coplanar points; a planar target falls back to SQPnP."""
    rng = np.random.default_rng(12)
    P = np.c_[rng.uniform(-60, 60, (10, 2)), np.zeros(10)]
    R, t = random_pose(6)
    uv = project(P, R, t, K_LMO)
    uv[:outliers] += 50.0
    res = solve_pnp_ransac(P, uv, K_LMO)
    assert res.num_inliers == 10 - outliers
    assert rotation_angle_deg(res.R_cam_from_obj, R) < 1e-4
    np.testing.assert_allclose(res.t_cam_from_obj_mm, t, atol=1e-3)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.sampled_from([1e-200, 1e-30, 1e30, 1e150, 1e200, 1e300]))
def test_extreme_coordinates_fail_as_solver_errors(seed: int, scale: float) -> None:
    """Overflowing inputs reach the compiled kernels: they must come back as the solver's own
    errors (a 4xx or a dropped object), never as numba's LinAlgError (a 500)."""
    rng = np.random.default_rng(seed)
    P = rng.uniform(-60, 60, (9, 3)) * scale
    uv = rng.uniform(0, 640, (9, 2))
    with np.errstate(all="ignore"), contextlib.suppress(GeometryError):
        solve_pnp_ransac(P, uv, K_LMO, weights=rng.uniform(0.1, 1.0, 9))
