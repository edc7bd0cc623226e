"""Shared fixtures of the geometry tests: a camera, a pose, and helpers to make known answers."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

K_LMO = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])


def random_pose(
    seed: int, distance_mm: float = 600.0
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """A random rotation and a translation ``distance_mm`` in front of the camera."""
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    t = np.array([rng.uniform(-60, 60), rng.uniform(-60, 60), distance_mm])
    return R, t


def project(
    P: NDArray[np.float64], R: NDArray[np.float64], t: NDArray[np.float64], K: NDArray[np.float64]
) -> NDArray[np.float64]:
    X = P @ R.T + t
    uv = X @ K.T
    return uv[:, :2] / uv[:, 2:]


@pytest.fixture
def K() -> NDArray[np.float64]:
    return K_LMO.copy()
