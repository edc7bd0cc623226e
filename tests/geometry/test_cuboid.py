"""Category-level cuboids: round trips with a known box, an OpenCV cross-check, depth scale."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from service.errors import DegenerateInput
from service.geometry.cuboid import (
    CuboidFit,
    _ray_box_depths,
    box_signs,
    fit_cuboid,
    scale_from_depth,
)
from service.geometry.transforms import box_keypoints_mm, project_points

K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
H, W = 480, 640
PRIOR_MM = np.array([90.0, 100.0, 90.0])
ROT_TOL_DEG = 3.0  # with 0.5 px keypoint noise on boxes 60-200 px across
T_TOL_MM = 20.0  # at 400-900 mm
SIZE_TOL = 0.10  # relative, the two free sides (the prior alone is off by up to 40%)


def rotation_error_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    c = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def random_box(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    R = cv2.Rodrigues(rng.normal(size=3) * 0.8)[0]
    size = np.array([80.0, 110.0, 70.0]) * rng.uniform(0.7, 1.3, 3)
    t = np.array([rng.uniform(-80, 80), rng.uniform(-60, 60), rng.uniform(400, 900)])
    return R, t, size


def project(R: np.ndarray, t: np.ndarray, size: np.ndarray) -> np.ndarray:
    return project_points(box_signs() * size / 2, R, t, K)


def test_box_signs_are_the_store_keypoint_order() -> None:
    box = {"min_x": -1.0, "min_y": -2.0, "min_z": -3.0, "size_x": 2.0, "size_y": 4.0, "size_z": 6.0}
    np.testing.assert_array_equal(box_signs() * [1.0, 2.0, 3.0], box_keypoints_mm(box))


@pytest.mark.parametrize("seed", range(8))
def test_fit_recovers_a_box_of_unknown_proportions(seed: int) -> None:
    rng = np.random.default_rng(seed)
    R, t, size = random_box(rng)
    uv = project(R, t, size) + rng.normal(size=(9, 2)) * 0.5
    fit = fit_cuboid(uv, K, PRIOR_MM, fixed_axis=1)
    assert fit.size_mm[1] == pytest.approx(PRIOR_MM[1])
    true = fit.scaled(size[1] / fit.size_mm[1])  # the fixed side at its true length
    assert rotation_error_deg(true.R_cam_from_box, R) < ROT_TOL_DEG
    assert np.linalg.norm(true.t_cam_from_box_mm - t) < T_TOL_MM
    np.testing.assert_allclose(true.size_mm, size, rtol=SIZE_TOL)
    assert fit.reprojection_error_px < 1.0


def test_noise_free_fit_is_exact_and_matches_opencv_on_the_known_box() -> None:
    R, t, size = random_box(np.random.default_rng(42))
    uv = project(R, t, size)
    fit = fit_cuboid(uv, K, size * [1.3, 1.0, 0.8], fixed_axis=1)  # wrong proportions prior
    assert rotation_error_deg(fit.R_cam_from_box, R) < 0.05
    np.testing.assert_allclose(fit.t_cam_from_box_mm, t, atol=0.5)
    np.testing.assert_allclose(fit.size_mm, size, rtol=2e-3)
    # independent reference: OpenCV's PnP given the true box
    ok, rvec, tvec = cv2.solvePnP(box_signs() * size / 2, uv, K, None, flags=cv2.SOLVEPNP_SQPNP)
    assert ok
    assert rotation_error_deg(cv2.Rodrigues(rvec)[0], fit.R_cam_from_box) < 0.05
    np.testing.assert_allclose(tvec.reshape(3), fit.t_cam_from_box_mm, atol=0.5)


def test_scaling_keeps_the_projection() -> None:
    R, t, size = random_box(np.random.default_rng(3))
    fit = CuboidFit(R, t, size, 0.0)
    big = fit.scaled(2.5)
    np.testing.assert_allclose(
        project(big.R_cam_from_box, big.t_cam_from_box_mm, big.size_mm), project(R, t, size)
    )
    np.testing.assert_allclose(big.size_mm, 2.5 * size)


def box_depth(R: np.ndarray, t: np.ndarray, size: np.ndarray, wall_mm: float) -> np.ndarray:
    """Depth of the box's visible faces, mm, with a wall behind it."""
    vv, uu = np.mgrid[0:H, 0:W]
    near, _ = _ray_box_depths(
        np.c_[uu.ravel(), vv.ravel()].astype(float), K, CuboidFit(R, t, size, 0.0)
    )
    depth = near.reshape(H, W)
    depth[~np.isfinite(depth)] = wall_mm
    return depth


@pytest.mark.parametrize("seed", range(4))
def test_depth_gives_the_scale(seed: int) -> None:
    rng = np.random.default_rng(10 + seed)
    R, t, size = random_box(rng)
    depth = box_depth(R, t, size, wall_mm=t[2] + 250.0)
    depth *= 1.0 + rng.normal(size=depth.shape) * 0.002  # 0.2% depth noise
    depth[rng.random(depth.shape) < 0.2] = 0.0  # and holes
    fit = fit_cuboid(project(R, t, size) + rng.normal(size=(9, 2)) * 0.3, K, PRIOR_MM, fixed_axis=1)
    factor, points = scale_from_depth(fit, depth, K)
    assert points > 200
    assert factor * fit.size_mm[1] == pytest.approx(size[1], rel=0.03)


def test_depth_scale_needs_depth_on_the_box() -> None:
    R, t, size = random_box(np.random.default_rng(5))
    with pytest.raises(DegenerateInput):
        scale_from_depth(CuboidFit(R, t, size, 0.0), np.zeros((H, W)), K)


def test_degenerate_keypoints_are_refused() -> None:
    with pytest.raises(DegenerateInput):
        fit_cuboid(np.zeros((9, 2)), K, PRIOR_MM, fixed_axis=1)
    with pytest.raises(DegenerateInput):
        fit_cuboid(np.zeros((8, 2)), K, PRIOR_MM, fixed_axis=1)
    uv = project(*random_box(np.random.default_rng(0)))
    with pytest.raises(DegenerateInput):
        fit_cuboid(uv, K, PRIOR_MM, fixed_axis=3)
    with pytest.raises(DegenerateInput):
        fit_cuboid(uv, K, -PRIOR_MM, fixed_axis=1)
