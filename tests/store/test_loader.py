"""Store loading: manifests checked against graphs and contracts, errors name file and field."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from service.errors import ManifestError, StoreError
from service.kinds.registry import KINDS
from service.store.loader import load_store, onnx_session_factory
from service.testing.stores import Scenario

FACTORY = onnx_session_factory(1, 1)


@pytest.fixture
def store_copy(scenario: Scenario, tmp_path: Path) -> Path:
    dst = tmp_path / "store"
    shutil.copytree(scenario.store, dst)
    return dst


def edit(path: Path, change) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def test_the_fixture_store_loads(store_copy: Path) -> None:
    store = load_store(store_copy, FACTORY)
    assert set(store.pipelines) == {
        f"test-{k}" for k in ("keypoints2d", "vectorfield", "keypoints3d", "densepose", "nocs")
    }
    assert store.default_pipeline == "test-keypoints2d"
    assert store.models["det"].version == 1


def test_output_name_mismatch_names_file_and_field(store_copy: Path) -> None:
    m = store_copy / "models/pose-keypoints2d/manifest.json"
    edit(m, lambda d: d["outputs"][0].update(name="kps"))
    with pytest.raises(ManifestError) as info:
        load_store(store_copy, FACTORY)
    assert str(m) in info.value.detail


def test_graph_shape_mismatch(store_copy: Path) -> None:
    m = store_copy / "models/pose-keypoints2d/manifest.json"
    edit(m, lambda d: d["outputs"][0].update(shape=[-1, 1, 8, 2]))
    with pytest.raises(ManifestError, match=r"outputs\[0\]\.shape"):
        load_store(store_copy, FACTORY)


def test_dtype_mismatch(store_copy: Path) -> None:
    m = store_copy / "models/det/manifest.json"
    edit(m, lambda d: d["inputs"][0].update(dtype="uint8"))
    with pytest.raises(ManifestError, match=r"inputs\[0\]\.dtype"):
        load_store(store_copy, FACTORY)


def test_unknown_kind_and_missing_field(store_copy: Path) -> None:
    m = store_copy / "models/det/manifest.json"
    edit(m, lambda d: d.update(kind="yolov5"))
    with pytest.raises(ManifestError, match="kind"):
        load_store(store_copy, FACTORY)
    edit(m, lambda d: (d.update(kind="yolov8"), d.pop("classes")))
    with pytest.raises(ManifestError, match="classes"):
        load_store(store_copy, FACTORY)


@pytest.mark.parametrize(
    "model,change,field,needle",
    [
        (
            "pose-nocs",
            lambda d: d.update(kind="keypoints4d"),
            "kind",
            "unknown kind 'keypoints4d'; known: " + ", ".join(KINDS),
        ),
        ("det", lambda d: d.update(role="pose"), "role", "is a detector kind"),
        ("det", lambda d: d["outputs"].append(dict(d["outputs"][0], name="more")), "outputs", ""),
        ("det", lambda d: d["outputs"][0].update(shape=[-1, 6, 16]), "outputs[0].shape", "4 + 1"),
    ],
    ids=["unknown-kind", "role", "one-output", "4+C"],
)
def test_contract_breaches_name_file_and_field(
    store_copy: Path, model: str, change, field: str, needle: str
) -> None:
    m = store_copy / f"models/{model}/manifest.json"
    edit(m, change)
    with pytest.raises(ManifestError) as info:
        load_store(store_copy, FACTORY)
    assert info.value.field == field and info.value.path == str(m) and needle in info.value.detail


def test_corrupt_onnx_file_is_a_store_error(store_copy: Path) -> None:
    (store_copy / "models/det/1/model.onnx").write_bytes(b"not a model")
    with pytest.raises(StoreError, match="model.onnx"):
        load_store(store_copy, FACTORY)


def test_pipeline_naming_a_missing_model(store_copy: Path) -> None:
    p = store_copy / "pipelines/test-nocs.json"
    edit(p, lambda d: d.update(pose_model="nope"))
    with pytest.raises(ManifestError) as info:
        load_store(store_copy, FACTORY)
    assert "pose_model" in info.value.detail and "test-nocs.json" in info.value.detail


def test_keypoint_count_must_match_the_object_set(store_copy: Path) -> None:
    o = store_copy / "objects/test/objects.json"
    edit(o, lambda d: d["objects"][0].update(keypoints_mm=d["objects"][0]["keypoints_mm"][:8]))
    with pytest.raises(ManifestError, match="predicts 9 keypoints"):
        load_store(store_copy, FACTORY)


def test_rgbd_kind_without_num_points(store_copy: Path) -> None:
    m = store_copy / "models/pose-densepose/manifest.json"
    edit(m, lambda d: d["preprocess"].update(num_points=0))
    with pytest.raises(ManifestError, match="num_points"):
        load_store(store_copy, FACTORY)


def test_two_default_pipelines(store_copy: Path) -> None:
    edit(store_copy / "pipelines/test-nocs.json", lambda d: d.update(default=True))
    with pytest.raises(StoreError, match="several pipelines"):
        load_store(store_copy, FACTORY)


def test_missing_store_folder(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match="not found"):
        load_store(tmp_path / "nope", FACTORY)


def test_a_pipeline_refining_by_default_needs_each_objects_points(store_copy: Path) -> None:
    pipe = store_copy / "pipelines/test-keypoints3d.json"
    edit(pipe, lambda d: d.update(refine="icp"))
    assert load_store(store_copy, FACTORY).pipelines["test-keypoints3d"].refine == "icp"
    edit(store_copy / "objects/test/objects.json", lambda d: d["objects"][0].pop("points"))
    with pytest.raises(ManifestError) as info:
        load_store(store_copy, FACTORY)
    assert info.value.field == "refine" and "surface points" in info.value.detail
    edit(pipe, lambda d: d.update(refine="magic"))
    with pytest.raises(ManifestError, match="refine"):
        load_store(store_copy, FACTORY)
