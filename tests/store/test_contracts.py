"""Manifests against their kind's contract: the optional ``points_uv`` input of the RGB-D kinds."""

from __future__ import annotations

import json
from typing import Any

import pytest

from service.errors import ManifestError
from service.kinds.registry import KINDS
from service.store.contracts import check_contract
from service.store.manifest import ModelManifest
from service.testing.stores import NUM_POINTS, Scenario

UV = {"name": "points_uv", "shape": [-1, NUM_POINTS, 2], "dtype": "float32"}


def _manifest(scenario: Scenario, kind: str, *extra_inputs: dict[str, Any]) -> ModelManifest:
    """The fixture store's manifest of kind ``kind`` with ``extra_inputs`` appended."""
    data = json.loads((scenario.store / f"models/pose-{kind}/manifest.json").read_text())
    data["inputs"] += list(extra_inputs)
    return ModelManifest.model_validate(data)


def test_only_the_rgbd_point_kinds_take_points_uv() -> None:
    takes = {n for n, k in KINDS.items() if "points_uv" in k.contract.optional_inputs}
    assert takes == {"keypoints3d", "densepose"}
    assert all(k.contract.optional_inputs["points_uv"] == 3 for n, k in KINDS.items() if n in takes)


@pytest.mark.parametrize("kind", ["keypoints3d", "densepose"])
def test_points_uv_of_rank_3_is_accepted(scenario: Scenario, kind: str) -> None:
    check_contract(_manifest(scenario, kind, UV), path="m.json")
    check_contract(_manifest(scenario, kind), path="m.json")  # still optional


@pytest.mark.parametrize("kind", ["keypoints3d", "densepose"])
@pytest.mark.parametrize("shape", [[-1, NUM_POINTS], [-1, 1, NUM_POINTS, 2]])
def test_points_uv_of_another_rank_is_refused(
    scenario: Scenario, kind: str, shape: list[int]
) -> None:
    with pytest.raises(ManifestError) as info:
        check_contract(_manifest(scenario, kind, dict(UV, shape=shape)), path="m.json")
    assert info.value.field == "inputs.points_uv.shape" and "rank 3" in info.value.detail


@pytest.mark.parametrize(
    "kind,name", [("densepose", "points_xy"), ("keypoints3d", "uv"), ("keypoints2d", "points_uv")]
)
def test_unknown_inputs_are_still_refused(scenario: Scenario, kind: str, name: str) -> None:
    with pytest.raises(ManifestError) as info:
        check_contract(_manifest(scenario, kind, dict(UV, name=name)), path="m.json")
    assert info.value.field == "inputs" and f"takes no input(s) {name}" in info.value.detail


def test_points_uv_does_not_stand_in_for_points(scenario: Scenario) -> None:
    m = _manifest(scenario, "densepose", UV).model_dump()
    m["inputs"] = [t for t in m["inputs"] if t["name"] != "points"]
    with pytest.raises(ManifestError, match="needs an input 'points'"):
        check_contract(ModelManifest.model_validate(m), path="m.json")


@pytest.mark.parametrize(
    "shape", [[-1, NUM_POINTS + 1, 2], [-1, NUM_POINTS, 3], [-1, -1, 2]], ids=["n", "axis", "dyn"]
)
def test_points_uv_must_have_num_points_rows_of_two(scenario: Scenario, shape: list[int]) -> None:
    manifest = _manifest(scenario, "densepose", dict(UV, shape=shape))
    if shape[1] == -1:  # a dynamic point axis is allowed; num_points fixes it at run time
        check_contract(manifest, path="m.json")
        return
    with pytest.raises(ManifestError) as info:
        check_contract(manifest, path="m.json")
    assert info.value.field == "inputs.points_uv.shape"
    assert f"[B,{NUM_POINTS},2]" in info.value.detail


def test_points_must_have_num_points_rows_of_three(scenario: Scenario) -> None:
    m = _manifest(scenario, "keypoints3d").model_dump()
    m["preprocess"]["num_points"] = NUM_POINTS * 2
    with pytest.raises(ManifestError) as info:
        check_contract(ModelManifest.model_validate(m), path="m.json")
    assert info.value.field == "inputs.points.shape"
