"""A store whose detector has the end-to-end output form serves the same poses."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import httpx
import numpy as np

from service.api.app import create_app
from service.testing.onnx_graphs import end2end_detector
from service.testing.stores import DET_INPUT, Scenario, detection_box
from tests.conftest import make_settings, running_client


async def test_end2end_detector(scenario: Scenario, tmp_path: Path) -> None:
    store = tmp_path / "store"
    shutil.copytree(scenario.store, store)
    box_in, _ = detection_box()
    end2end_detector(store / "models/det/1/model.onnx", DET_INPUT, box_in[None], [0])
    manifest = json.loads((store / "models/det/manifest.json").read_text())
    manifest["kind"] = "end2end"
    manifest["outputs"] = [
        {"name": "boxes", "shape": [-1, 8, 4], "dtype": "float32"},
        {"name": "scores", "shape": [-1, 8], "dtype": "float32"},
        {"name": "labels", "shape": [-1, 8], "dtype": "int64"},
    ]
    (store / "models/det/manifest.json").write_text(json.dumps(manifest))
    app = create_app(make_settings(store))
    async with running_client(app) as c:
        r: httpx.Response = await c.post(
            "/v1/pose",
            files={"rgb": ("a.png", scenario.rgb_png, "image/png")},
            data={"camera": json.dumps(scenario.camera)},
        )
    assert r.status_code == 200, r.text
    (pose,) = r.json()["poses"]
    np.testing.assert_allclose(
        np.array(pose["translation_m"]) * 1000, scenario.t_cam_from_obj_mm, atol=1.0
    )
    np.testing.assert_allclose(pose["bbox_xyxy"], scenario.box_xyxy, atol=0.01)
