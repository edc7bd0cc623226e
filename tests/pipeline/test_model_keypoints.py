"""A keypoint model's own keypoints (its manifest's ``keypoints_mm``, PVNet's surface keypoints)
take the place of the object set's box keypoints in the solve."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from service.api.app import create_app
from service.errors import ManifestError
from service.geometry.transforms import box_keypoints_mm
from service.store.loader import load_store, onnx_session_factory
from service.store.manifest import ModelManifest
from service.testing.stores import BOX_CENTRE_MM, BOX_MM, OBJECT_ID, Scenario, build_store
from tests.conftest import make_settings, running_client

# nine points that are not the box's: the corners pulled halfway to the centre, then the centre
OWN_KEYPOINTS_MM = np.vstack(
    [BOX_CENTRE_MM + 0.5 * (box_keypoints_mm(BOX_MM)[:8] - BOX_CENTRE_MM), BOX_CENTRE_MM]
)
PIPELINES = ("test-keypoints2d", "test-vectorfield")


@pytest.fixture(scope="module")
def own_store(tmp_path_factory: pytest.TempPathFactory) -> Scenario:
    root = tmp_path_factory.mktemp("own-keypoints")
    return build_store(
        root, kinds=("keypoints2d", "vectorfield"), model_keypoints_mm=OWN_KEYPOINTS_MM
    )


async def _translation_mm(store: Path, sc: Scenario, pipeline: str) -> np.ndarray:
    async with running_client(create_app(make_settings(store))) as c:
        r = await c.post(
            "/v1/pose",
            files={"rgb": ("a.png", sc.rgb_png, "image/png")},
            data={"camera": json.dumps(sc.camera), "pipeline": pipeline},
        )
    assert r.status_code == 200, r.text
    (pose,) = r.json()["poses"]
    return np.array(pose["translation_m"]) * 1000


@pytest.mark.parametrize("pipeline", PIPELINES)
async def test_the_solve_uses_the_model_keypoints(own_store: Scenario, pipeline: str) -> None:
    t = await _translation_mm(own_store.store, own_store, pipeline)
    np.testing.assert_allclose(t, own_store.t_cam_from_obj_mm, atol=1.0)


@pytest.mark.parametrize("pipeline", PIPELINES)
async def test_without_them_the_same_outputs_give_another_pose(
    own_store: Scenario, pipeline: str, tmp_path: Path
) -> None:
    """The control: the same graphs solved against the object set's box keypoints."""
    store = tmp_path / "store"
    shutil.copytree(own_store.store, store)
    for man in store.glob("models/pose-*/manifest.json"):
        m = json.loads(man.read_text())
        m.pop("keypoints_mm")
        man.write_text(json.dumps(m))
    t = await _translation_mm(store, own_store, pipeline)
    assert np.linalg.norm(t - own_store.t_cam_from_obj_mm) > 50.0


def _manifest_with(keypoints: dict) -> dict:
    return {
        "name": "m",
        "role": "pose",
        "kind": "keypoints2d",
        "inputs": [{"name": "image", "shape": [-1, 3, 8, 8], "dtype": "float32"}],
        "outputs": [{"name": "keypoints", "shape": [-1, 1, 9, 2], "dtype": "float32"}],
        "preprocess": {"input_size": [8, 8]},
        "classes": [OBJECT_ID],
        "keypoints_mm": keypoints,
    }


def test_the_manifest_needs_them_for_every_class_alike() -> None:
    nine = OWN_KEYPOINTS_MM.tolist()
    ok = ModelManifest.model_validate(_manifest_with({str(OBJECT_ID): nine}))
    assert ok.keypoints_mm is not None and len(ok.keypoints_mm[OBJECT_ID]) == 9
    with pytest.raises(ValueError, match="keypoints_mm has objects"):
        ModelManifest.model_validate(_manifest_with({"99": nine}))
    with pytest.raises(ValueError, match="same number"):
        ModelManifest.model_validate(_manifest_with({str(OBJECT_ID): nine[:2]}))


def test_a_count_that_differs_from_the_outputs_fails_loading(
    own_store: Scenario, tmp_path: Path
) -> None:
    store = tmp_path / "store"
    shutil.copytree(own_store.store, store)
    man = store / "models/pose-keypoints2d/manifest.json"
    m = json.loads(man.read_text())
    m["keypoints_mm"] = {str(OBJECT_ID): OWN_KEYPOINTS_MM[:8].tolist()}
    man.write_text(json.dumps(m))
    why = "predicts 9 keypoints but object 7 its manifest gives 8"
    with pytest.raises(ManifestError, match=why):
        load_store(store, onnx_session_factory(1, 1))
