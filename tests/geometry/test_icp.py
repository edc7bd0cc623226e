from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from service.errors import DegenerateInput, ShapeError, SolverFailed
from service.geometry.icp import _NearestCache, refine_icp
from service.geometry.normals import estimate_normals
from service.geometry.transforms import rotation_angle_deg


def _blob(n: int, seed: int) -> np.ndarray:
    """n points uniform on the surface of an asymmetric L-shaped solid (two boxes), mm."""
    rng = np.random.default_rng(seed)
    boxes = [
        (np.array([-40.0, -25.0, -15.0]), np.array([80.0, 50.0, 30.0])),
        (np.array([10.0, 25.0, -15.0]), np.array([30.0, 30.0, 50.0])),
    ]
    faces = []
    for lo, size in boxes:
        for axis in range(3):
            for side in (0.0, 1.0):
                u, v = [i for i in range(3) if i != axis]
                faces.append((lo, size, axis, side, u, v, size[u] * size[v]))
    area = np.array([f[-1] for f in faces])
    pick = rng.choice(len(faces), size=n, p=area / area.sum())
    pts = np.empty((n, 3))
    for i, (lo, size, axis, side, u, v, _) in enumerate(faces):
        sel = pick == i
        k = int(sel.sum())
        q = np.empty((k, 3))
        q[:, axis] = side
        q[:, u], q[:, v] = rng.random(k), rng.random(k)
        pts[sel] = lo + q * size
    return pts


def _scene(
    seed: int, noise: float
) -> tuple[np.random.Generator, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """2000 model points; the observation is a denser, independent sample of the same surface
    (as depth is), posed and with Gaussian noise of ``noise`` mm per axis."""
    rng = np.random.default_rng(seed)
    model = _blob(2000, seed)
    surface = _blob(8000, seed + 1000)
    R = Rotation.random(random_state=seed).as_matrix()
    t = np.array([10.0, -20.0, 700.0])
    observed = surface @ R.T + t + rng.normal(0, noise, surface.shape)
    return rng, model, R, t, observed


def test_recovers_a_perturbed_pose() -> None:
    """Start 3 deg and 5 mm off; 0.5 mm noise: back within 0.5 deg and 0.5 mm (point-to-point ICP
    between two different samplings of one surface keeps a bias of ~0.2 deg / 0.2 mm)."""
    rng, model, R, t, observed = _scene(0, 0.5)
    dR = Rotation.from_rotvec(np.radians(3.0) * np.array([0.6, -0.64, 0.48])).as_matrix()
    res = refine_icp(model, observed, dR @ R, t + [3.0, -2.0, 3.0], iterations=50)
    assert rotation_angle_deg(res.R, R) < 0.5
    assert np.linalg.norm(res.t_mm - t) < 0.5
    assert res.fitness == 1.0 and res.rmse_mm < 1.5


def test_noise_free_converges_exactly() -> None:
    """Observed = the model points themselves, posed: ICP lands on the pose (1e-3 deg, mm)."""
    _, model, R, t, _ = _scene(1, 0.0)
    observed = model @ R.T + t
    dR = Rotation.from_rotvec([0.01, 0.02, -0.01]).as_matrix()
    res = refine_icp(model, observed, dR @ R, t + 1.0, iterations=100, tolerance_mm=1e-6)
    assert rotation_angle_deg(res.R, R) < 1e-3
    assert np.linalg.norm(res.t_mm - t) < 1e-3


def test_partial_view_with_trimming() -> None:
    """Only the camera-facing half is observed, plus 5 % clutter; the caller passes the model's
    visible side at the initial pose (as the module asks) and trimming drops the clutter:
    within 1 deg and 1 mm."""
    rng, model, R, t, observed = _scene(2, 0.3)
    obs = observed[observed[:, 2] < t[2]]
    clutter = obs[:200] + rng.normal(0, 15, (200, 3))
    obs = np.vstack([obs, clutter])
    dR = Rotation.from_rotvec([0.02, -0.01, 0.015]).as_matrix()
    R0, t0 = dR @ R, t + np.array([2.0, 1.0, -2.0])
    visible = model[(model @ R0.T + t0)[:, 2] < t0[2]]
    res = refine_icp(visible, obs, R0, t0, trim_fraction=0.2, iterations=60)
    assert rotation_angle_deg(res.R, R) < 1.0
    assert np.linalg.norm(res.t_mm - t) < 1.0
    assert res.fitness > 0.9


def test_errors() -> None:
    _, model, R, t, observed = _scene(3, 0.0)
    with pytest.raises(SolverFailed):
        refine_icp(model, observed + 1000.0, R, t)
    with pytest.raises(DegenerateInput):
        refine_icp(model[:2], observed, R, t)
    with pytest.raises(ShapeError):
        refine_icp(model, observed, R, t, trim_fraction=1.0)
    with pytest.raises(ShapeError):
        refine_icp(model[:, :2], observed, R, t)


@pytest.mark.parametrize("seed", range(4))
def test_point_to_plane_is_accurate_and_converges_in_few_iterations(seed: int) -> None:
    """3 deg and 5 mm off, 0.5 mm noise, a different sampling of the surface than the model's:
    point-to-plane lands within 0.25 deg and 0.15 mm (point-to-point kept a ~0.2 deg / 0.2 mm
    bias here) and meets the 1e-3 mm tolerance within 20 iterations (it needed 20-35 and more)."""
    _, model, R, t, observed = _scene(10 + seed, 0.5)
    dR = Rotation.from_rotvec(np.radians(3.0) * np.array([0.6, -0.64, 0.48])).as_matrix()
    res = refine_icp(model, observed, dR @ R, t + [3.0, -2.0, 3.0], iterations=50)
    assert rotation_angle_deg(res.R, R) < 0.25
    assert np.linalg.norm(res.t_mm - t) < 0.15
    assert res.converged and res.iterations <= 20


def test_given_normals_are_used_as_estimated_ones() -> None:
    """Normals passed in (e.g. computed once per object) give the result of estimating them;
    their sign does not matter."""
    _, model, R, t, observed = _scene(4, 0.5)
    dR = Rotation.from_rotvec([0.02, -0.01, 0.015]).as_matrix()
    normals = estimate_normals(model)
    flip = np.where(np.arange(len(model)) % 2 == 0, 1.0, -1.0)[:, None]
    a = refine_icp(model, observed, dR @ R, t + 2.0)
    b = refine_icp(model, observed, dR @ R, t + 2.0, normals_model=normals * flip)
    np.testing.assert_allclose(b.R, a.R, atol=1e-9)
    np.testing.assert_allclose(b.t_mm, a.t_mm, atol=1e-9)
    assert (a.iterations, a.fitness) == (b.iterations, b.fitness)
    with pytest.raises(ShapeError):
        refine_icp(model, observed, R, t, normals_model=normals[:-1])


def test_nearest_cache_answers_as_a_fresh_query() -> None:
    """The cache of the k nearest observed points (re-queried only where they may have changed)
    returns exactly what a KD-tree query returns, as the points move by small and large steps."""
    rng = np.random.default_rng(7)
    observed = _blob(3000, 7) + rng.normal(0, 0.5, (3000, 3))
    tree = cKDTree(observed)
    cache = _NearestCache(observed, tree, 5.0, 3)
    X = _blob(800, 8)
    X[:20] += 30.0  # some points with no observed point within the bound
    for step in (0.0, 0.05, 0.2, 0.01, 1.0, 3.0, 0.1):
        X = X + rng.normal(0, step, X.shape)
        dist, partners = cache.partners(X)
        d_ref, nn_ref = tree.query(X, k=3, distance_upper_bound=5.0)
        np.testing.assert_allclose(dist, d_ref[:, 0], rtol=1e-12)
        ok = np.isfinite(d_ref)
        w = np.where(ok, 1.0 / (np.where(ok, d_ref, 0.0) ** 2 + (5e-6) ** 2), 0.0)
        some = ok[:, 0]
        ref = (observed[np.where(ok, nn_ref, 0)] * w[..., None]).sum(axis=1)[some]
        np.testing.assert_allclose(partners[some], ref / w[some].sum(axis=1)[:, None], rtol=1e-9)
