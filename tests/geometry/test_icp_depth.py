"""Point-to-plane ICP against a depth image (projective association): refine_icp_depth."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from service.errors import DegenerateInput, ShapeError, SolverFailed
from service.geometry.icp import refine_icp_depth
from service.geometry.normals import estimate_normals
from service.geometry.transforms import rotation_angle_deg
from tests.geometry.test_icp import _blob

K = np.array([[300.0, 0.0, 80.0], [0.0, 300.0, 60.0], [0.0, 0.0, 1.0]])
SHAPE = (120, 160)


# the two boxes (corner, size; mm) of test_icp's L-shaped solid, which _blob samples
BOXES = [((-40.0, -25.0, -15.0), (80.0, 50.0, 30.0)), ((10.0, 25.0, -15.0), (30.0, 30.0, 50.0))]


def _depth_image(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The exact depth image (mm, 0 where the ray misses) of the solid at pose (R, t): each
    pixel's ray intersected with the boxes (slab method), nearest hit."""
    v, u = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]].astype(np.float64)
    rays = np.stack(((u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)), -1)
    d = rays.reshape(-1, 3) @ R  # ray directions in the object frame (z-depth parameter)
    o = -R.T @ t  # the camera centre in the object frame
    best = np.full(d.shape[0], np.inf)
    for lo, size in BOXES:
        lo_a, hi_a = np.array(lo), np.array(lo) + np.array(size)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo_a - o) / d, (hi_a - o) / d
        near = np.nanmax(np.minimum(t1, t2), axis=1)
        far = np.nanmin(np.maximum(t1, t2), axis=1)
        hit = (near <= far) & (near > 0)
        best = np.where(hit & (near < best), near, best)
    return np.where(np.isfinite(best), best, 0.0).reshape(SHAPE)


def _scene(seed: int, noise_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The model (1500 points of the solid), its pose, and the depth image of the solid with
    Gaussian noise of ``noise_mm`` on each depth."""
    rng = np.random.default_rng(seed)
    model = _blob(1500, seed)
    R = Rotation.random(random_state=seed).as_matrix()
    t = np.array([5.0, -10.0, 700.0])
    depth = _depth_image(R, t)
    depth[depth > 0] += rng.normal(0.0, noise_mm, int((depth > 0).sum()))
    return model, R, t, depth


def _visible(model: np.ndarray, R: np.ndarray, t: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """The model points the camera sees at (R, t): within 3 mm of the depth at their pixel."""
    X = model @ R.T + t
    uv = np.rint(X[:, :2] / X[:, 2:3] * (K[0, 0], K[1, 1]) + (K[0, 2], K[1, 2])).astype(int)
    d = depth[uv[:, 1].clip(0, SHAPE[0] - 1), uv[:, 0].clip(0, SHAPE[1] - 1)]
    return model[np.abs(X[:, 2] - d) < 3.0]


@pytest.mark.parametrize("seed", range(4))
def test_recovers_a_perturbed_pose(seed: int) -> None:
    """3 deg and 5 mm off, 0.5 mm depth noise, 2.3 mm pixels: back within 0.6 deg and 0.6 mm,
    converged to 0.1 mm within 20 iterations."""
    model, R, t, depth = _scene(seed, 0.5)
    visible = _visible(model, R, t, depth)
    dR = Rotation.from_rotvec(np.radians(3.0) * np.array([0.6, -0.64, 0.48])).as_matrix()
    res = refine_icp_depth(
        visible, estimate_normals(visible), depth, K, dR @ R, t + [3.0, -2.0, 3.0]
    )
    assert rotation_angle_deg(res.R, R) < 0.6
    assert np.linalg.norm(res.t_mm - t) < 0.6
    assert res.converged and res.iterations <= 20
    assert res.fitness > 0.95 and res.rmse_mm < 2.0


def test_noise_free_lands_on_the_pose() -> None:
    """No noise, 1 deg and 2 mm off: within 0.2 deg and 0.2 mm (what the pixel grid leaves)."""
    model, R, t, depth = _scene(7, 0.0)
    visible = _visible(model, R, t, depth)
    dR = Rotation.from_rotvec([0.01, -0.012, 0.008]).as_matrix()
    res = refine_icp_depth(
        visible, estimate_normals(visible), depth, K, dR @ R, t + 2.0, tolerance_mm=1e-3
    )
    assert rotation_angle_deg(res.R, R) < 0.2
    assert np.linalg.norm(res.t_mm - t) < 0.2


def test_holes_and_clutter_are_tolerated() -> None:
    """A third of the depth pixels missing and a box of clutter in front of part of the object,
    with trimming: still within 1 deg and 1 mm."""
    model, R, t, depth = _scene(3, 0.3)
    visible = _visible(model, R, t, depth)
    rng = np.random.default_rng(0)
    depth[rng.random(depth.shape) < 0.33] = 0.0
    ys, xs = np.nonzero(depth)
    y0, x0 = int(np.median(ys)), int(np.median(xs))
    depth[y0 : y0 + 8, x0 : x0 + 8] = np.where(depth[y0 : y0 + 8, x0 : x0 + 8] > 0, 640.0, 0.0)
    dR = Rotation.from_rotvec([0.02, -0.01, 0.015]).as_matrix()
    res = refine_icp_depth(
        visible,
        estimate_normals(visible),
        depth,
        K,
        dR @ R,
        t + [2.0, 1.0, -2.0],
        trim_fraction=0.2,
    )
    assert rotation_angle_deg(res.R, R) < 1.0
    assert np.linalg.norm(res.t_mm - t) < 1.0


def test_nan_depth_is_no_measurement() -> None:
    """NaN and negative depth pixels count as missing, as 0 does: the same result."""
    model, R, t, depth = _scene(5, 0.3)
    visible = _visible(model, R, t, depth)
    normals = estimate_normals(visible)
    R0, t0 = Rotation.from_rotvec([0.01, 0.01, 0.0]).as_matrix() @ R, t + 1.0
    a = refine_icp_depth(visible, normals, depth, K, R0, t0)
    odd = depth.copy()
    empty = np.flatnonzero(depth.ravel() == 0)
    odd.ravel()[empty[::2]] = np.nan
    odd.ravel()[empty[1::2]] = -5.0
    b = refine_icp_depth(visible, normals, odd, K, R0, t0)
    np.testing.assert_allclose(b.R, a.R, atol=1e-12)
    np.testing.assert_allclose(b.t_mm, a.t_mm, atol=1e-9)


def test_errors() -> None:
    model, R, t, depth = _scene(6, 0.0)
    normals = estimate_normals(model)
    with pytest.raises(SolverFailed):  # the object 1 m behind its depth
        refine_icp_depth(model, normals, depth, K, R, t + [0.0, 0.0, 1000.0])
    with pytest.raises(SolverFailed):  # outside the image
        refine_icp_depth(model, normals, depth, K, R, t + [5000.0, 0.0, 0.0])
    with pytest.raises(DegenerateInput):
        refine_icp_depth(model[:2], normals[:2], depth, K, R, t)
    with pytest.raises(ShapeError):
        refine_icp_depth(model, normals[:-1], depth, K, R, t)
    with pytest.raises(ShapeError):
        refine_icp_depth(model, normals, depth[0], K, R, t)
    with pytest.raises(ShapeError):
        refine_icp_depth(model, normals, depth, K, R, t, trim_fraction=1.0)
