"""Tests of service.geometry.metrics against hand-computed answers and brute-force references."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from service.errors import ShapeError
from service.geometry import metrics as m
from service.geometry.symmetries import symmetry_transformations
from tests.geometry.conftest import EGGBOX_SYM

K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])


def box_pts(a: float = 40.0, b: float = 20.0, c: float = 10.0) -> np.ndarray:
    """Corners of an axis-aligned box (8, 3) mm: 180-degree symmetric about z."""
    return np.array([[x, y, z] for x in (-a, a) for y in (-b, b) for z in (-c, c)], dtype=float)


def flipped_box() -> tuple[np.ndarray, list, np.ndarray, np.ndarray, np.ndarray]:
    """``box_pts()``, its 180-degree symmetry about z, a ground-truth pose 600 mm in front of the
    camera, and the flip about z: ``pts, syms, R_gt, t_gt, flip``."""
    syms = symmetry_transformations(
        {"symmetries_discrete": [[-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]]}
    )
    return box_pts(), syms, np.eye(3), np.array([0.0, 0.0, 600.0]), np.diag([-1.0, -1.0, 1.0])


def random_pose(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    R = Rotation.random(random_state=rng).as_matrix()
    t = np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(400, 900)])
    return R, t


def test_add_translation_offset_is_its_norm() -> None:
    pts = np.random.default_rng(0).normal(size=(100, 3)) * 30
    R = np.eye(3)
    t = np.array([0, 0, 500.0])
    assert m.add(R, t + [3.0, 4.0, 0.0], R, t, pts) == pytest.approx(5.0)
    assert m.add(R, t, R, t, pts) == 0.0


def test_add_s_matches_brute_force() -> None:
    rng = np.random.default_rng(1)
    pts = rng.normal(size=(500, 3)) * 40
    tree = cKDTree(pts)
    for _ in range(5):
        R_gt, t_gt = random_pose(rng)
        R_est = Rotation.from_rotvec(rng.normal(size=3) * 0.2).as_matrix() @ R_gt
        t_est = t_gt + rng.normal(size=3) * 5
        gt = pts @ R_gt.T + t_gt
        est = pts @ R_est.T + t_est
        brute = np.linalg.norm(gt[:, None] - est[None], axis=2).min(axis=1).mean()
        assert m.add_s(R_est, t_est, R_gt, t_gt, pts) == pytest.approx(brute, rel=1e-9)
        assert m.add_s(R_est, t_est, R_gt, t_gt, pts, tree=tree) == pytest.approx(brute, rel=1e-9)
        assert m.adi(R_est, t_est, R_gt, t_gt, pts) == pytest.approx(brute, rel=1e-9)


def test_add_s_zero_for_symmetric_flip_but_add_is_not() -> None:
    pts, _, R_gt, t_gt, flip = flipped_box()
    assert m.add_s(R_gt @ flip, t_gt, R_gt, t_gt, pts) == pytest.approx(0.0, abs=1e-9)
    assert m.add(R_gt @ flip, t_gt, R_gt, t_gt, pts) > 40.0
    assert m.add_or_adds(R_gt @ flip, t_gt, R_gt, t_gt, pts, symmetric=True) < 1e-9
    assert m.add_or_adds(R_gt @ flip, t_gt, R_gt, t_gt, pts, symmetric=False) > 40.0


def test_add_s_rejects_foreign_tree() -> None:
    pts = box_pts()
    with pytest.raises(ShapeError):
        m.add_s(np.eye(3), [0, 0, 1.0], np.eye(3), [0, 0, 1.0], pts, tree=cKDTree(pts[:4]))


def test_mssd_hand_computed_box_with_180_symmetry() -> None:
    pts, syms, R_gt, t_gt, flip = flipped_box()
    # The flipped pose shifted by 3 mm: only the shift remains once the symmetry is used.
    assert m.mssd(R_gt @ flip, t_gt + [3, 0, 0], R_gt, t_gt, pts, syms) == pytest.approx(3.0)
    # Without the symmetry the farthest corner moved by 2 * sqrt(40^2 + 20^2) (+ the shift).
    no_sym = symmetry_transformations({})
    assert m.mssd(R_gt @ flip, t_gt, R_gt, t_gt, pts, no_sym) == pytest.approx(
        2 * math.hypot(40, 20)
    )
    # A 90-degree turn about z: corner (40, 20) -> (-20, 40); the flip gives (20, -40) instead;
    # both are sqrt(60^2 + 20^2) from the corner, so the symmetry does not help.
    rz = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    assert m.mssd(rz, t_gt, R_gt, t_gt, pts, syms) == pytest.approx(math.hypot(60, 20))


def test_mspd_hand_computed_translation_in_x() -> None:
    pts, syms, R_gt, t_gt, flip = flipped_box()
    # A shift of 2 mm in x moves a point at depth z by fx * 2 / z px; nearest corners z = 590.
    e = m.mspd(R_gt @ flip, t_gt + [2, 0, 0], R_gt, t_gt, pts, K, syms)
    assert e == pytest.approx(600.0 * 2.0 / 590.0)


def test_mssd_eggbox_symmetry_from_models_info() -> None:
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(300, 3)) * np.array([75.0, 53.0, 34.0])
    syms = symmetry_transformations({"symmetries_discrete": [EGGBOX_SYM]})
    R_gt, t_gt = random_pose(rng)
    R_s, t_s = syms[1]
    R_est, t_est = R_gt @ R_s, R_gt @ t_s + t_gt
    assert m.mssd(R_est, t_est, R_gt, t_gt, pts, syms) < 1e-9
    assert m.mspd(R_est, t_est, R_gt, t_gt, pts, K, syms) < 1e-9
    assert m.add(R_est, t_est, R_gt, t_gt, pts) > 50.0


def test_mssd_continuous_symmetry_within_discretisation_step() -> None:
    # A cylinder-like point set symmetric about z; a rotation by any angle costs at most one step.
    rng = np.random.default_rng(3)
    ang = rng.uniform(0, 2 * np.pi, 400)
    pts = np.stack([50 * np.cos(ang), 50 * np.sin(ang), rng.uniform(-30, 30, 400)], axis=1)
    info = {
        "diameter": 2 * math.hypot(50, 30),
        "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}],
    }
    syms = symmetry_transformations(info)
    R_gt, t_gt = np.eye(3), np.array([0.0, 0.0, 700.0])
    R_est = Rotation.from_euler("z", 1.2345).as_matrix()
    assert m.mssd(R_est, t_gt, R_gt, t_gt, pts, syms) <= 0.01 * info["diameter"]


def test_auc_add() -> None:
    assert m.auc_add(np.zeros(10)) == pytest.approx(1.0)
    assert m.auc_add(np.full(4, np.inf)) == 0.0
    assert m.auc_add([]) == 0.0
    # VOCap (YCB-Video toolbox): recall points [0, 25, 50, 100] mm, accuracies [0, 1/4, 2/4, 2/4]
    # -> (25 * 1/4 + 25 * 2/4 + 50 * 2/4) / 100; the exact step-curve area would be 0.3125.
    assert m.auc_add([25.0, np.inf, 50.0, 150.0]) == pytest.approx(0.4375)
    # Many errors spread evenly on 0..100: the area tends to one half.
    assert m.auc_add(np.linspace(0, 100, 10001)) == pytest.approx(0.5, abs=1e-3)
    assert m.auc_add([20.0, np.inf], max_threshold_mm=40.0) == pytest.approx(0.5)


def test_projection_error_and_re_te() -> None:
    pts = box_pts()
    R, t = np.eye(3), np.array([0.0, 0.0, 600.0])
    # A shift in z by 0 and in x by 1 mm at depth 600 +- 10 moves each point fx / z px.
    expected = np.mean(600.0 / (600.0 + pts[:, 2]))
    assert m.projection_error_2d(R, t + [1, 0, 0], R, t, pts, K) == pytest.approx(expected)
    assert m.proj(R, t, R, t, pts, K) == 0.0
    rz = Rotation.from_euler("z", 7, degrees=True).as_matrix()
    assert m.rotation_error_deg(rz, R) == pytest.approx(7.0)
    assert m.re(R, R) == 0.0
    assert m.translation_error_cm([0, 0, 0], [30, 40, 0]) == pytest.approx(5.0)
    assert m.te([0, 0, 0], [30, 40, 0]) == pytest.approx(50.0)


def test_guards() -> None:
    with pytest.raises(ShapeError):
        m.add(np.eye(2), [0, 0, 1], np.eye(3), [0, 0, 1], box_pts())
    with pytest.raises(ShapeError):
        m.add(np.eye(3), [0, 0, 1], np.eye(3), [0, 0, 1], np.zeros((4, 2)))


def test_vsd_hand_counts() -> None:
    gt = np.zeros((4, 4))
    gt[:2, :2] = 500.0  # 4 pixels
    est = np.zeros((4, 4))
    est[:2, :2] = 500.0
    est[0, 0] = 520.0  # 20 mm off: 0.2 of a 100 mm diameter
    est[2, 2] = 500.0  # one pixel outside the gt silhouette
    test = gt.copy()
    errs = m.vsd(est, gt, test, 15.0, [0.1, 0.3], True, 100.0)
    # Union 5 px, intersection 3 px visible in both ((0,0) is hidden behind the test surface for
    # est, but visible in gt and est > 0 so it counts for est): inter 4, union 5.
    assert errs == pytest.approx([(1 + 1) / 5, (0 + 1) / 5])
    assert m.vsd(est * 0, gt * 0, test * 0, 15.0, [0.1], True, 100.0) == [1.0]
    assert m.vsd(gt, gt, test, 15.0, [0.05], True, 100.0) == [0.0]


def test_vsd_occlusion_and_missing_depth() -> None:
    gt = np.full((2, 2), 600.0)
    test = np.array([[400.0, 0.0], [600.0, 600.0]])  # (0,0) occluded, (0,1) no depth
    est = gt + 100.0  # everything 100 mm behind: hidden where the test surface is at 600
    errs = m.vsd(est, gt, test, 15.0, [0.5], True, 100.0)
    # V_gt = {(0,1), (1,0), (1,1)}; V_est = {(0,1)} by missing depth, plus V_gt & est > 0 -> same
    # 3 px; inter 3, dists 100 mm = 1.0 diameter >= 0.5 -> 3 costs over a union of 3.
    assert errs == [1.0]


def test_depth_to_distance_on_axis_and_off() -> None:
    Kd = np.array([[100.0, 0, 1.0], [0, 100.0, 1.0], [0, 0, 1]])
    d = np.full((3, 3), 200.0)
    dist = m.depth_to_distance(d, Kd)
    assert dist[1, 1] == pytest.approx(200.0)
    assert dist[1, 2] == pytest.approx(200.0 * math.sqrt(1 + 0.01**2))


def _vsd_reference(est, gt, test, delta, taus, diameter, K):
    """BOP's pose_error.vsd step by step on the full frame (distance images, bop19 masks)."""
    h, w = est.shape
    xs, ys = np.meshgrid(np.arange(w), np.arange(h))
    scale = np.sqrt(((xs - K[0, 2]) / K[0, 0]) ** 2 + ((ys - K[1, 2]) / K[1, 1]) ** 2 + 1)
    de, dg, dt = est * scale, gt * scale, test * scale
    vg = np.logical_and(np.logical_or(dg - dt <= delta, dt == 0), dg > 0)
    ve = np.logical_and(np.logical_or(de - dt <= delta, dt == 0), de > 0)
    ve = np.logical_or(ve, np.logical_and(vg, de > 0))
    inter, union = vg & ve, vg | ve
    if union.sum() == 0:
        return [1.0] * len(taus)
    dists = np.abs(dg[inter] - de[inter]) / diameter
    return [((dists >= tau).sum() + union.sum() - inter.sum()) / union.sum() for tau in taus]


def test_vsd_matches_full_frame_reference() -> None:
    rng = np.random.default_rng(4)
    Kd = np.array([[300.0, 0, 41.0], [0, 310.0, 27.0], [0, 0, 1]])
    for _ in range(5):
        gt = np.zeros((60, 80))
        est = np.zeros((60, 80))
        gt[10:30, 40:70] = rng.uniform(480, 520, (20, 30))
        est[15:40, 35:60] = rng.uniform(470, 540, (25, 25))
        test = rng.uniform(450, 600, (60, 80))
        test[rng.random((60, 80)) < 0.1] = 0.0
        taus = [0.05, 0.1, 0.3, 0.5]
        got = m.vsd(est, gt, test, 15.0, taus, True, 100.0, K=Kd)
        np.testing.assert_allclose(got, _vsd_reference(est, gt, test, 15.0, taus, 100.0, Kd))


def test_model_tree_cache_follows_content() -> None:
    pts = np.random.default_rng(5).normal(size=(50, 3))
    tree = m.model_tree(pts)
    assert m.model_tree(pts.copy()) is tree
    moved = pts.copy()
    moved[0] += 1.0
    assert m.model_tree(moved) is not tree
    # add_s without a tree uses the tree of the points it is given, before and after a change.
    R, t = np.eye(3), np.array([0.0, 0.0, 500.0])
    assert m.add_s(R, t + [1.0, 0, 0], R, t, pts) == pytest.approx(
        np.linalg.norm((pts + [1.0, 0, 0])[None] - pts[:, None], axis=2).min(axis=1).mean()
    )
    assert m.add_s(R, t, R, t, moved) == 0.0
