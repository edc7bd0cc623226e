"""The compiled PnP kernels against plain numpy and OpenCV on known answers."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from service.geometry import kernels, pnp_kernels
from service.geometry._jit import kernel, seed_cache
from service.geometry.reprojection import Reprojection, refine_lm
from tests.geometry.conftest import K_LMO, project, random_pose

K_SKEW = K_LMO.copy()
K_SKEW[0, 1] = 2.0


def test_rotation_matrix_is_opencvs_rodrigues() -> None:
    rng = np.random.default_rng(5)
    rvecs = np.vstack([np.zeros(3), [1e-14, 0, 0], rng.normal(size=(6, 3)), [np.pi, 0, 0]])
    for rv in rvecs:
        np.testing.assert_allclose(
            pnp_kernels.rotation_matrix(rv), cv2.Rodrigues(rv)[0], atol=1e-12
        )


def test_sq_errors_through_a_skewed_camera_and_behind_it() -> None:
    rng = np.random.default_rng(6)
    P, uv = rng.uniform(-60, 60, (9, 3)), rng.uniform(0, 640, (9, 2))
    for seed, z in ((1, 600.0), (2, 900.0), (3, -500.0)):
        R, t = random_pose(seed)
        t = np.array([t[0], t[1], z])
        e2 = pnp_kernels.sq_errors(P, uv, K_SKEW, R, t)
        ref = ((project(P, R, t, K_SKEW) - uv) ** 2).sum(axis=1)
        ref[(P @ R.T + t)[:, 2] <= 0] = np.inf
        np.testing.assert_allclose(e2, ref, rtol=1e-10)


def test_chunk_best_scores_every_point_and_prefers_the_inlier_sample() -> None:
    rng = np.random.default_rng(8)
    P = rng.uniform(-60, 60, (9, 3))
    R, t = random_pose(3)
    uv = project(P, R, t, K_LMO)
    uv[[0, 1]] += 40.0  # two outliers
    thr2 = 64.0
    bad = np.array([[0, 1, 2]], dtype=np.int64)
    good = np.array([[2, 5, 7]], dtype=np.int64)
    cost_bad = pnp_kernels.p3p_chunk_best(P, uv, K_LMO, bad, thr2)[0]
    cost, Rb, tb = pnp_kernels.p3p_chunk_best(P, uv, K_LMO, np.vstack([bad, good]), thr2)
    assert cost < cost_bad
    np.testing.assert_allclose(Rb, R, atol=1e-6)
    e2 = pnp_kernels.sq_errors(P, uv, K_LMO, Rb, tb)
    assert cost == pytest.approx(np.minimum(e2, thr2).sum())
    assert cost == pytest.approx(2 * thr2, rel=1e-6)  # the two outliers, capped
    none = pnp_kernels.p3p_chunk_best(P, uv, K_LMO, np.array([[0, 0, 1]], dtype=np.int64), thr2)
    assert none[0] == np.inf


@pytest.mark.parametrize("K", [K_LMO, K_SKEW], ids=["plain", "skewed"])
def test_weighted_lm_reaches_the_weighted_optimum(K: np.ndarray) -> None:
    rng = np.random.default_rng(9)
    P = rng.uniform(-60, 60, (9, 3))
    R, t = random_pose(4)
    uv = project(P, R, t, K) + rng.normal(0, 1.0, (9, 2))
    w = rng.uniform(0.2, 1.0, 9)
    R0 = cv2.Rodrigues(cv2.Rodrigues(R)[0] + 0.02)[0]
    Rx, tx, e2 = refine_lm(Reprojection(P, uv, K), R0, t + [3.0, -2.0, 15.0], weights=w)
    np.testing.assert_allclose(Rx @ Rx.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(e2, ((project(P, Rx, tx, K) - uv) ** 2).sum(axis=1), rtol=1e-9)

    def cost(R_: np.ndarray, t_: np.ndarray) -> float:
        return float((w * ((project(P, R_, t_, K) - uv) ** 2).sum(axis=1)).sum())

    best = cost(Rx, tx)
    for axis in np.eye(3):  # a local minimum of the weighted cost, to the step tolerance
        for sign in (-1.0, 1.0):
            assert cost(cv2.Rodrigues(sign * 1e-3 * axis)[0] @ Rx, tx) > best
            assert cost(Rx, tx + sign * 0.1 * axis) > best


def test_whitened_lm_with_identity_is_the_unweighted_fit() -> None:
    rng = np.random.default_rng(10)
    P = rng.uniform(-60, 60, (9, 3))
    R, t = random_pose(5)
    uv = project(P, R, t, K_LMO) + rng.normal(0, 0.5, (9, 2))
    prob = Reprojection(P, uv, K_LMO)
    Ra, ta, _ = refine_lm(prob, R, t)
    Rb, tb, _ = refine_lm(prob, R, t, whiten=np.broadcast_to(np.eye(2), (9, 2, 2)))
    np.testing.assert_allclose(Ra, Rb, atol=1e-12)
    np.testing.assert_allclose(ta, tb, atol=1e-12)
    ok, rv, tv = cv2.solvePnP(P, uv, K_LMO, None, cv2.Rodrigues(R)[0], t.copy(), True)
    rv, tv = cv2.solvePnPRefineLM(P, uv, K_LMO, None, rv, tv)
    np.testing.assert_allclose(ta, tv[:, 0], atol=1e-3)
    np.testing.assert_allclose(Ra, cv2.Rodrigues(rv)[0], atol=1e-6)


def test_warm_up_runs() -> None:
    pnp_kernels.warm_up()


def test_a_kernel_without_a_cache_location_is_compiled_uncached() -> None:
    # a function with no source file (exec'd) is one numba cannot cache: what a read-only install
    # without NUMBA_CACHE_DIR gives every kernel
    scope: dict[str, object] = {}
    exec("def double(x):\n    return 2.0 * x\n", scope)  # noqa: S102 - a sourceless function
    compiled = kernel(scope["double"])  # type: ignore[arg-type]
    assert compiled(1.5) == 3.0


def test_seed_cache_copies_into_an_empty_cache_only(tmp_path: Path) -> None:
    seed = tmp_path / "seed"
    (seed / "sub").mkdir(parents=True)
    (seed / "sub" / "k.nbi").write_bytes(b"index")
    cache = tmp_path / "cache"
    (cache / "sub").mkdir(parents=True)  # what numba makes as the kernels are imported
    assert seed_cache(seed, str(cache))
    assert (cache / "sub" / "k.nbi").read_bytes() == b"index"
    (seed / "sub" / "k.nbi").write_bytes(b"newer")
    assert not seed_cache(seed, str(cache))  # a cache with files is the process's own
    assert (cache / "sub" / "k.nbi").read_bytes() == b"index"
    assert not seed_cache(tmp_path / "missing", str(tmp_path / "other"))


def test_every_kernel_warms_up() -> None:
    kernels.warm_up()
