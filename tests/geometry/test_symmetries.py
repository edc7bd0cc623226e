"""Tests of service.geometry.symmetries: BOP's symmetry sets, discretisation count and step."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from service.errors import ShapeError
from service.geometry.symmetries import (
    has_symmetries,
    rotation_about_axis,
    stack_symmetries,
    symmetry_transformations,
)
from tests.geometry.conftest import EGGBOX_SYM, GLUE_SYM


def test_no_symmetry_gives_identity_only() -> None:
    syms = symmetry_transformations({"diameter": 100.0})
    assert len(syms) == 1
    np.testing.assert_array_equal(syms[0][0], np.eye(3))
    np.testing.assert_array_equal(syms[0][1], np.zeros(3))
    assert not has_symmetries({"diameter": 100.0})


@pytest.mark.parametrize("sym", [EGGBOX_SYM, GLUE_SYM])
def test_discrete_symmetry_is_identity_plus_matrix(sym: list[float]) -> None:
    syms = symmetry_transformations({"symmetries_discrete": [sym]})
    assert len(syms) == 2
    m = np.asarray(sym).reshape(4, 4)
    np.testing.assert_allclose(syms[1][0], m[:3, :3])
    np.testing.assert_allclose(syms[1][1], m[:3, 3])
    # A 180-degree turn: trace(R) = -1 up to the annotation's rounding.
    assert abs(np.trace(syms[1][0]) + 1.0) < 1e-3


def test_lmo_models_info_symmetric_objects(lmo_dir: Path) -> None:
    info = json.loads((lmo_dir / "models_eval" / "models_info.json").read_text())
    symmetric = sorted(int(k) for k, v in info.items() if has_symmetries(v))
    assert symmetric == [10, 11]
    assert len(symmetry_transformations(info["10"])) == 2


@pytest.mark.parametrize(("step", "count"), [(0.01, 315), (0.05, 63), (0.1, 32)])
def test_continuous_discretisation_count_and_step(step: float, count: int) -> None:
    offset = np.array([1.0, -2.0, 3.0])
    info = {
        "diameter": 100.0,
        "symmetries_continuous": [{"axis": [0, 0, 2.0], "offset": offset.tolist()}],
    }
    syms = symmetry_transformations(info, max_sym_disc_step=step)
    assert len(syms) == count == math.ceil(math.pi / step)
    # Each is a rotation about the axis through the offset point: the offset stays fixed.
    R, t = stack_symmetries(syms)
    np.testing.assert_allclose(
        np.einsum("sij,j->si", R, offset) + t, np.tile(offset, (count, 1)), atol=1e-12
    )
    # Step of a point at half the diameter from the axis is at most step * diameter.
    p = offset + np.array([50.0, 0.0, 0.0])
    moved = np.einsum("sij,j->si", R, p) + t
    gaps = np.linalg.norm(np.diff(np.vstack([moved, moved[:1]]), axis=0), axis=1)
    assert gaps.max() <= step * 100.0 + 1e-9
    np.testing.assert_allclose(gaps, gaps[0])


def test_continuous_combined_with_discrete() -> None:
    flip = [1, 0, 0, 0, 0, -1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1]  # 180 deg about x
    info = {
        "symmetries_discrete": [flip],
        "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}],
    }
    syms = symmetry_transformations(info, max_sym_disc_step=0.1)
    # BOP: the identity, then the 31 non-zero z steps composed with the identity and the flip
    assert len(syms) == 1 + 2 * (32 - 1)
    for R, _ in syms:
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
    # The last 31 are the flip followed by the z rotations: z axis maps to -z.
    for R, _ in syms[1 + 31 :]:
        np.testing.assert_allclose(R @ [0, 0, 1.0], [0, 0, -1.0], atol=1e-12)
    for R, _ in syms[: 1 + 31]:
        np.testing.assert_allclose(R @ [0, 0, 1.0], [0, 0, 1.0], atol=1e-12)


def test_rotation_about_axis_right_handed() -> None:
    R = rotation_about_axis(math.pi / 2, np.array([0.0, 0.0, 5.0]))
    np.testing.assert_allclose(R @ [1.0, 0, 0], [0, 1.0, 0], atol=1e-12)


def test_bad_entries_raise_shape_error() -> None:
    with pytest.raises(ShapeError):
        symmetry_transformations({"symmetries_discrete": [[1, 0, 0]]})
    with pytest.raises(ShapeError):
        symmetry_transformations(
            {"symmetries_continuous": [{"axis": [0, 0, 0], "offset": [0, 0, 0]}]}
        )
    with pytest.raises(ShapeError):
        symmetry_transformations({"symmetries_continuous": [{"axis": [0, 0, 1]}]})
    with pytest.raises(ShapeError):
        symmetry_transformations({}, max_sym_disc_step=0.0)
