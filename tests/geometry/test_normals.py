from __future__ import annotations

import numpy as np
import pytest

from service.errors import DegenerateInput, ShapeError
from service.geometry.normals import estimate_normals, smallest_eigenvectors


def test_closed_form_matches_eigh() -> None:
    """Against numpy's LAPACK eigensolver on random covariances (eigenvector up to sign)."""
    rng = np.random.default_rng(0)
    A = rng.normal(size=(2000, 3, 4))
    C = A @ A.transpose(0, 2, 1)
    v = smallest_eigenvectors(C)
    _, V = np.linalg.eigh(C)
    np.testing.assert_allclose(np.abs((v * V[:, :, 0]).sum(axis=1)), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-12)


def test_degenerate_matrices() -> None:
    C = np.array([np.diag([3.0, 2.0, 0.0]), np.zeros((3, 3)), 5.0 * np.eye(3)])
    v = smallest_eigenvectors(C)
    np.testing.assert_allclose(np.abs(v[0]), [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_array_equal(v[1:], 0.0)  # no preferred direction


def test_normals_of_a_plane_and_a_sphere() -> None:
    rng = np.random.default_rng(1)
    n = np.array([1.0, -2.0, 0.5]) / np.linalg.norm([1.0, -2.0, 0.5])
    u = np.cross(n, [0.0, 0.0, 1.0])
    u /= np.linalg.norm(u)
    plane = rng.uniform(-50, 50, (500, 2)) @ np.stack([u, np.cross(n, u)]) + 300.0
    np.testing.assert_allclose(np.abs(estimate_normals(plane) @ n), 1.0, atol=1e-9)
    sphere = rng.normal(size=(4000, 3))
    sphere *= 40.0 / np.linalg.norm(sphere, axis=1, keepdims=True)
    cos = np.abs((estimate_normals(sphere) * sphere).sum(axis=1)) / 40.0
    assert cos.min() > 0.99  # radial, up to the curvature over a neighbourhood


def test_errors() -> None:
    with pytest.raises(DegenerateInput):
        estimate_normals(np.zeros((2, 3)))
    with pytest.raises(ShapeError):
        estimate_normals(np.zeros((10, 2)))
    with pytest.raises(ShapeError):
        estimate_normals(np.zeros((10, 3)), neighbours=2)
