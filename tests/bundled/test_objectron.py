"""The imported MediaPipe Objectron pipelines on real photographs, through the ASGI app.

The photographs: scikit-image's ``coffee`` (an espresso cup on a saucer, found by the detector)
and tests/data/real/cat_000032.jpg (a mug on a cluttered desk, too small for the detector: its
box is given). The ONNX models are compared with the TFLite reference outputs the importer
stored beside them (``verification.npz``), so no TFLite is needed here.
"""

from __future__ import annotations

import json
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import onnxruntime as ort
import pytest
from skimage import data

from service.api.app import create_app
from service.client.encoding import encode_pose_request
from service.geometry.cuboid import CuboidFit, _ray_box_depths
from service.kinds.ssd import decode_ssd
from tests.conftest import make_settings, running_client
from training.import_objectron import CATEGORIES, double
from training.ssd_anchors import OIDV4_ANCHORS, ssd_anchors

ROOT = Path(__file__).resolve().parents[2]
STORE = ROOT / "model_store"
DESK = ROOT / "tests/data/real/cat_000032.jpg"
DESK_CAMERA = {"fx": 572.4114, "fy": 573.57043, "cx": 325.2611, "cy": 242.04899}
DESK_MUG_BOX = [360.0, 180.0, 410.0, 235.0]  # handle included
DESK_MUG_CENTRE = np.array([381.5, 208.5])  # of its body, x 360-403, y 182-235, by eye
# no intrinsics ship with the coffee photo (600 x 400): a 53-degree field of view
COFFEE_CAMERA = {"fx": 600.0, "fy": 600.0, "cx": 300.0, "cy": 200.0}
COFFEE_CUP_BOX = np.array([172.0, 17.0, 411.0, 300.0])  # rim to base, handle included, by eye
POSES = ["objectron-" + c.name for c in CATEGORIES]
MODELS = ["objectron-detector", *POSES]
KEYPOINT_TOL_PX = 0.05  # crop pixels (measured at import: <= 2.3e-4)

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The bundled store's Objectron part only (the LM-O models are not needed here)."""
    root = tmp_path_factory.mktemp("objectron-store")
    for sub in ("models", "objects", "pipelines"):
        (root / sub).mkdir()
    for name in MODELS:
        (root / "models" / name).symlink_to(STORE / "models" / name)
    (root / "objects/objectron").symlink_to(STORE / "objects/objectron")
    for name in POSES:
        (root / "pipelines" / f"{name}.json").symlink_to(STORE / "pipelines" / f"{name}.json")
    return root


@pytest.fixture
async def client(store: Path) -> AsyncIterator[httpx.AsyncClient]:
    app = create_app(make_settings(store, batching={"warmup": False}))
    async with running_client(app) as c:
        yield c


async def pose_request(
    c: httpx.AsyncClient, rgb: Any, camera: dict[str, float], path: str = "/v1/pose", **options: Any
) -> httpx.Response:
    body, ctype = encode_pose_request(rgb, camera=camera, pipeline="objectron-cup", **options)
    return await c.post(path, content=body, headers={"content-type": ctype})


@pytest.mark.parametrize("name", MODELS)
def test_the_onnx_models_match_the_tflite_reference(name: str) -> None:
    folder = STORE / "models" / name
    ref = dict(np.load(folder / "verification.npz"))
    x_u8 = double(ref.pop("inputs_half_u8"))
    sess = ort.InferenceSession(str(folder / "1/model.onnx"), providers=["CPUExecutionProvider"])
    (inp,) = sess.get_inputs()
    if name == "objectron-detector":
        x = x_u8.astype(np.float32) / 127.5 - 1.0
    else:
        x = x_u8.astype(np.float32) / 255.0
    out = dict(
        zip(
            [o.name for o in sess.get_outputs()],
            sess.run(None, {inp.name: x.transpose(0, 3, 1, 2)}),
            strict=True,
        )
    )
    assert set(out) == set(ref)
    if name == "objectron-detector":
        np.testing.assert_allclose(out["box_deltas"], ref["box_deltas"], atol=1e-3)
        np.testing.assert_array_equal(out["anchors"], ref["anchors"])
        np.testing.assert_allclose(out["anchors"][0], ssd_anchors(OIDV4_ANCHORS) * 300, rtol=1e-6)
        # a logit is either the reference's or, at a near tie of two classes, masked the other way
        close = np.abs(out["class_logits"] - ref["class_logits"]) < 1e-3
        assert close.mean() > 0.9999
    else:
        err_px = np.abs(out["keypoints"] - ref["keypoints"]).max() * 224
        assert err_px < KEYPOINT_TOL_PX
        np.testing.assert_allclose(out["confidence"], ref["confidence"], atol=1e-3)


def test_the_detector_finds_the_coffee_cup_alone() -> None:
    folder = STORE / "models/objectron-detector"
    ref = np.load(folder / "verification.npz")
    det = decode_ssd(
        ref["box_deltas"][0],
        ref["class_logits"][0],
        ref["anchors"][0],
        num_classes=4,
        score_threshold=0.4,
        iou_threshold=0.4,
        max_detections=20,
    )
    assert det.class_idx.tolist() == [0]  # one cup (class 0 = object 1, cup), nothing else


async def test_models_lists_the_four_category_pipelines(client: httpx.AsyncClient) -> None:
    r = await client.get("/v1/models")
    assert r.status_code == 200
    pipelines = {p["name"]: p for p in r.json()["pipelines"]}
    assert set(pipelines) == set(POSES)
    for c in CATEGORIES:
        p = pipelines[f"objectron-{c.name}"]
        assert p["licence"] == "Apache-2.0"
        assert "@mediapipe/objectron@0.4.1675468480" in p["source"]
        assert p["detector"]["kind"] == "ssd" and p["kind"] == "keypoints2d"
        (obj,) = p["objects"]
        assert obj["name"] == c.name and obj["scale_axis"] == "y"
        assert obj["default_size_m"] == pytest.approx(c.box_mm[1] / 1000)


def centre_px(pose: dict[str, Any]) -> np.ndarray:
    return np.asarray(pose["cuboid_px"][8])


async def test_the_coffee_cup_is_found_and_its_cuboid_sits_on_it(
    client: httpx.AsyncClient,
) -> None:
    r = await pose_request(client, data.coffee(), COFFEE_CAMERA)
    assert r.status_code == 200, r.text
    (pose,) = r.json()["poses"]
    assert pose["object_name"] == "cup" and 0.4 <= pose["detection_score"] < 1.0
    x0, y0, x1, y1 = COFFEE_CUP_BOX
    c = centre_px(pose)
    assert x0 < c[0] < x1 and y0 < c[1] < y1
    assert np.linalg.norm(c - (COFFEE_CUP_BOX[:2] + COFFEE_CUP_BOX[2:]) / 2) < 20.0
    corners = np.asarray(pose["cuboid_px"][:8])
    assert np.all((corners > np.array([x0, y0]) - 40) & (corners < np.array([x1, y1]) + 40))
    assert pose["size_m"][1] == pytest.approx(0.095)  # the typical cup: no size, no depth
    assert pose["solver"]["method"] == "cuboid_epnp_lm+default_size"
    assert pose["solver"]["reprojection_error_px"] < 8.0
    # up (the box's y axis) points up the image and towards the camera looking down on it
    up = np.asarray(pose["rotation"])[:, 1]
    assert up[1] < -0.3 and up[2] < -0.3

    png = await pose_request(client, data.coffee(), COFFEE_CAMERA, path="/v1/pose/render")
    assert png.status_code == 200 and png.headers["content-type"] == "image/png"
    drawn = cv2.imdecode(np.frombuffer(png.content, np.uint8), cv2.IMREAD_COLOR)
    assert drawn.shape == (400, 600, 3)


async def test_size_m_scales_the_translation(client: httpx.AsyncClient) -> None:
    default = (await pose_request(client, data.coffee(), COFFEE_CAMERA)).json()["poses"][0]
    r = await pose_request(client, data.coffee(), COFFEE_CAMERA, size_m=0.06)
    (pose,) = r.json()["poses"]
    assert pose["solver"]["method"] == "cuboid_epnp_lm+request_size"
    assert pose["size_m"][1] == pytest.approx(0.06)
    np.testing.assert_allclose(
        pose["translation_m"], np.asarray(default["translation_m"]) * 0.06 / 0.095, atol=1e-6
    )
    np.testing.assert_allclose(pose["cuboid_px"], default["cuboid_px"], atol=0.02)


async def test_depth_gives_the_scale(client: httpx.AsyncClient) -> None:
    """A depth image of the fitted box at 0.7 times its default size: the pipeline finds 0.7."""
    default = (await pose_request(client, data.coffee(), COFFEE_CAMERA)).json()["poses"][0]
    K = np.array([[600.0, 0, 300], [0, 600, 200], [0, 0, 1]])
    box = CuboidFit(
        np.asarray(default["rotation"]),
        np.asarray(default["translation_m"]) * 700.0,
        np.asarray(default["size_m"]) * 700.0,
        0.0,
    )
    vv, uu = np.mgrid[0:400, 0:600]
    near, _ = _ray_box_depths(np.c_[uu.ravel(), vv.ravel()].astype(float), K, box)
    depth = np.nan_to_num(near.reshape(400, 600), nan=0.0).astype(np.float32) / 1000.0
    r = await pose_request(client, data.coffee(), COFFEE_CAMERA, depth=depth)
    assert r.status_code == 200, r.text
    (pose,) = r.json()["poses"]
    assert pose["solver"]["method"] == "cuboid_epnp_lm+depth_scale"
    assert pose["size_m"][1] == pytest.approx(0.7 * 0.095, rel=0.02)


async def test_the_mug_on_the_desk_from_its_given_box(client: httpx.AsyncClient) -> None:
    r = await pose_request(
        client, DESK, DESK_CAMERA, boxes=[{"bbox_xyxy": DESK_MUG_BOX, "object": "cup"}]
    )
    assert r.status_code == 200, r.text
    body = r.json()
    (pose,) = body["poses"]
    assert pose["detection_score"] == 1.0 and body["batch"]["detector"] == 0
    assert pose["confidence"] > 0.9  # the model's presence score
    assert np.linalg.norm(centre_px(pose) - DESK_MUG_CENTRE) < 6.0
    corners = np.asarray(pose["cuboid_px"][:8])
    assert np.all((corners > [350, 170]) & (corners < [420, 245]))


async def test_a_box_without_a_cup_gives_no_pose(client: httpx.AsyncClient) -> None:
    """The yellow plastic cup at the right is a cup; the marker board below the toys is not:
    its presence score (~1e-5) is under the pipeline's min_keypoint_confidence (0.1)."""
    yellow_cup, markers = [498.0, 212.0, 549.0, 288.0], [120.0, 330.0, 200.0, 370.0]
    boxes = [{"bbox_xyxy": b, "object": "cup"} for b in (markers, yellow_cup)]
    r = await pose_request(client, DESK, DESK_CAMERA, boxes=boxes)
    assert r.status_code == 200, r.text
    (pose,) = r.json()["poses"]
    assert pose["bbox_xyxy"] == yellow_cup
    x0, y0, x1, y1 = yellow_cup
    c = centre_px(pose)
    assert x0 < c[0] < x1 and y0 < c[1] < y1


async def test_a_batch_of_crops_equals_single_calls(client: httpx.AsyncClient) -> None:
    boxes = [
        {"bbox_xyxy": [b[0] + d, b[1] - d, b[2] + d, b[3] + 2 * d], "object": "cup"}
        for d in (0.0, 2.0, -3.0, 5.0)
        for b in [DESK_MUG_BOX]
    ]
    together = await pose_request(client, DESK, DESK_CAMERA, boxes=boxes)
    assert together.status_code == 200, together.text
    assert together.json()["batch"]["pose"] == [4]
    for box, pose in zip(boxes, together.json()["poses"], strict=True):
        alone = await pose_request(client, DESK, DESK_CAMERA, boxes=[box])
        (single,) = alone.json()["poses"]
        assert alone.json()["batch"]["pose"] == [1]
        np.testing.assert_allclose(pose["cuboid_px"], single["cuboid_px"], atol=1e-3)
        np.testing.assert_allclose(pose["translation_m"], single["translation_m"], atol=1e-6)
        assert pose["confidence"] == pytest.approx(single["confidence"], abs=1e-6)


def test_the_model_cards_name_source_licence_and_error() -> None:
    for name in MODELS:
        card = (STORE / "models" / name / "MODEL_CARD.md").read_text()
        assert "@mediapipe/objectron@0.4.1675468480" in card and "sha256" in card
        assert "Apache" in card and "Conversion error" in card
        assert (STORE / "models" / name / "LICENSE").read_text().strip().startswith("Apache")
        manifest = json.loads((STORE / "models" / name / "manifest.json").read_text())
        assert manifest["inputs"][0]["shape"][0] == -1  # dynamic batch
