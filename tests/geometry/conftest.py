"""Shared fixtures of the geometry tests: a camera, a pose, and helpers to make known answers."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

# obj 10 (eggbox) and obj 11 (glue) of LM-O, copied from models_eval/models_info.json.
EGGBOX_SYM = [
    -0.999964,
    -0.00333777,
    -0.0077452,
    0.232611,
    0.00321462,
    -0.999869,
    0.0158593,
    0.694388,
    -0.00779712,
    0.0158338,
    0.999844,
    -0.0792063,
    0,
    0,
    0,
    1,
]
GLUE_SYM = [
    -0.999633,
    0.026679,
    0.00479336,
    -0.262139,
    -0.0266744,
    -0.999644,
    0.00100504,
    -0.197966,
    0.00481847,
    0.000876815,
    0.999988,
    0.0321652,
    0,
    0,
    0,
    1,
]

K_LMO = np.array([[572.4114, 0.0, 325.2611], [0.0, 573.57043, 242.04899], [0.0, 0.0, 1.0]])
# the 3D bounding box of LM-O obj 1 (ape), mm, rounded from models_info.json
APE_BOX_MM = {
    "min_x": -37.93,
    "min_y": -38.80,
    "min_z": -45.88,
    "size_x": 75.87,
    "size_y": 77.60,
    "size_z": 91.77,
}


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
