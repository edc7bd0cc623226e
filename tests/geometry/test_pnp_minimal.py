"""The start-free solvers (P3P, POSIT) on known answers."""

from __future__ import annotations

import numpy as np

from service.geometry.pnp_minimal import p3p, posit
from service.geometry.transforms import box_keypoints_mm, rotation_angle_deg
from tests.geometry.conftest import APE_BOX_MM, K_LMO, project, random_pose

K_SKEW = K_LMO.copy()
K_SKEW[0, 1] = 2.0
KP = box_keypoints_mm(APE_BOX_MM)


def test_p3p_finds_the_true_pose_among_its_solutions() -> None:
    rng = np.random.default_rng(7)
    K_inv = np.linalg.inv(K_SKEW)
    worst, solved = [], 0
    for seed in range(300):
        R, t = random_pose(seed, rng.uniform(300, 2000))
        P = rng.uniform(-60, 60, (3, 3))
        if ((P @ R.T + t)[:, 2] <= 10).any():
            continue
        h = np.c_[project(P, R, t, K_SKEW), np.ones(3)] @ K_inv.T
        count, Rs, ts = p3p(P, h / np.linalg.norm(h, axis=1, keepdims=True))
        assert count in (1, 2, 3, 4)
        solved += 1
        worst.append(
            min(np.abs(Rs[i] - R).max() + np.abs(ts[i] - t).max() / 1000 for i in range(count))
        )
    # Grunert's quartic loses digits on near-degenerate triangles: RANSAC hypotheses only need
    # to land in the inliers' basin (LO and LM refine them). The digits lost depend on the
    # code numba generates for the CPU: the 99th percentile was 1.3e-5 on one machine, under
    # 1e-5 on others
    assert solved > 250
    assert np.quantile(worst, 0.99) < 1e-4 and max(worst) < 1e-2


def test_p3p_of_a_degenerate_triangle_gives_nothing() -> None:
    P = np.array([[0.0, 0, 0], [0, 0, 0], [10, 0, 0]])
    rays = np.array([[0.0, 0, 1], [0.01, 0, 1], [0.02, 0, 1]])
    assert p3p(P, rays / np.linalg.norm(rays, axis=1, keepdims=True))[0] == 0


def test_posit_recovers_noise_free_poses_closely() -> None:
    rng = np.random.default_rng(11)
    for seed in range(50):
        R, t = random_pose(seed, rng.uniform(400, 1500))
        ok, Rp, tp = posit(KP, project(KP, R, t, K_SKEW), K_SKEW, np.ones(9), 20)
        assert ok
        # POSIT is a seed for LM: it stops at 1e-4 relative depth, not at the exact pose
        assert rotation_angle_deg(Rp, R) < 0.05
        assert np.linalg.norm(tp - t) < 1e-3 * t[2]
        np.testing.assert_allclose(Rp @ Rp.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(Rp) > 0


def test_posit_weights_leave_points_out() -> None:
    R, t = random_pose(3)
    uv = project(KP, R, t, K_LMO)
    uv[[0, 4]] += [60.0, -45.0]
    w = np.ones(9)
    w[[0, 4]] = 0.0
    ok, Rp, tp = posit(KP, uv, K_LMO, w, 20)
    assert ok and rotation_angle_deg(Rp, R) < 0.05


def test_posit_refuses_coplanar_points_and_no_weight() -> None:
    P = np.c_[np.random.default_rng(1).uniform(-50, 50, (9, 2)), np.zeros(9)]
    R, t = random_pose(4)
    uv = project(P, R, t, K_LMO)
    assert not posit(P, uv, K_LMO, np.ones(9), 20)[0]
    assert not posit(KP, project(KP, R, t, K_LMO), K_LMO, np.zeros(9), 20)[0]
