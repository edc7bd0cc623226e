"""POST /v1/pose and /v1/pose/render through the real ASGI app, for all five kinds."""

from __future__ import annotations

import base64
import json
import shutil

import cv2
import httpx
import numpy as np
import pytest

from service.api.app import create_app
from service.testing.stores import KINDS, Scenario, object_depth_png
from tests.conftest import make_settings, running_client

ROT_TOL_DEG = 0.5
T_TOL_MM = 1.0


def rotation_error_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    c = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def multipart(s: Scenario, *, depth: bool, **fields: str) -> dict:
    files = {"rgb": ("rgb.png", s.rgb_png, "image/png")}
    if depth:
        files["depth"] = ("depth.png", s.depth_png, "image/png")
    return {"files": files, "data": {"camera": json.dumps(s.camera), **fields}}


@pytest.mark.parametrize("kind", KINDS)
async def test_each_kind_returns_the_encoded_pose(
    client: httpx.AsyncClient, scenario: Scenario, kind: str
) -> None:
    needs_depth = kind in ("keypoints3d", "densepose", "nocs")
    r = await client.post(
        "/v1/pose", **multipart(scenario, depth=needs_depth, pipeline=f"test-{kind}")
    )
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["pipeline"]["kind"] == kind
    assert body["image"] == {"width": 640, "height": 480}
    assert len(body["poses"]) == 1
    pose = body["poses"][0]
    R = np.array(pose["rotation"])
    t_mm = np.array(pose["translation_m"]) * 1000.0
    assert rotation_error_deg(R, scenario.R_cam_from_obj) < ROT_TOL_DEG
    assert np.linalg.norm(t_mm - scenario.t_cam_from_obj_mm) < T_TOL_MM
    assert pose["object_id"] == 7 and pose["object_name"] == "widget"
    assert 0.0 < pose["confidence"] <= 1.0
    assert len(pose["cuboid_px"]) == 9
    q = np.array(pose["quaternion_xyzw"])
    assert abs(np.linalg.norm(q) - 1.0) < 1e-6
    assert (pose["size_m"] is not None) == (kind == "nocs")
    assert set(body["timings_ms"]) == {
        "fetch",
        "decode",
        "preprocess",
        "queue_wait",
        "detect",
        "pose",
        "solve",
        "refine",
        "total",
    }
    assert body["timings_ms"]["preprocess"] > 0.0  # letterbox and crops, apart from decode
    assert body["batch"]["detector"] >= 1 and all(b >= 1 for b in body["batch"]["pose"])


async def test_json_body_with_base64_images(client: httpx.AsyncClient, scenario: Scenario) -> None:
    body = {
        "rgb_base64": base64.b64encode(scenario.rgb_png).decode(),
        "depth_base64": base64.b64encode(scenario.depth_png).decode(),
        "camera": scenario.camera,
        "pipeline": "test-keypoints3d",
    }
    r = await client.post("/v1/pose", json=body)
    assert r.status_code == 200, r.text
    t_mm = np.array(r.json()["poses"][0]["translation_m"]) * 1000
    assert np.linalg.norm(t_mm - scenario.t_cam_from_obj_mm) < T_TOL_MM


async def test_depth_as_npy_in_metres(client: httpx.AsyncClient, scenario: Scenario) -> None:
    import io

    depth_m = np.full((480, 640), scenario.t_cam_from_obj_mm[2] / 1000.0, np.float32)
    buf = io.BytesIO()
    np.save(buf, depth_m)
    req = multipart(scenario, depth=False, pipeline="test-densepose")
    req["files"]["depth"] = ("depth.npy", buf.getvalue(), "application/octet-stream")
    r = await client.post("/v1/pose", **req)
    assert r.status_code == 200, r.text
    t_mm = np.array(r.json()["poses"][0]["translation_m"]) * 1000.0
    assert np.linalg.norm(t_mm - scenario.t_cam_from_obj_mm) < T_TOL_MM  # metres became mm


async def test_icp_refinement_keeps_a_correct_pose(
    client: httpx.AsyncClient, scenario: Scenario
) -> None:
    req = multipart(scenario, depth=False, pipeline="test-keypoints2d", refine="icp")
    req["files"]["depth"] = ("depth.png", object_depth_png(), "image/png")  # the object itself
    r = await client.post("/v1/pose", **req)
    assert r.status_code == 200, r.text
    pose = r.json()["poses"][0]
    assert pose["solver"]["refined"] is True and pose["solver"]["method"].endswith("+icp")
    assert pose["solver"]["fit_rmse_mm"] < 3.0  # depth in whole mm, 2000 model points
    assert r.json()["timings_ms"]["refine"] > 0.0
    R = np.array(pose["rotation"])
    t_mm = np.array(pose["translation_m"]) * 1000.0
    assert rotation_error_deg(R, scenario.R_cam_from_obj) < 1.0
    assert np.linalg.norm(t_mm - scenario.t_cam_from_obj_mm) < 2.0


async def test_a_pipeline_that_refines_by_default(scenario: Scenario, tmp_path) -> None:
    """A pipeline with ``refine: icp``: a request that sets no refine and sends depth is
    refined, ``refine=none`` is not, one without depth is answered unrefined, and
    GET /v1/models shows the default."""
    store = tmp_path / "store"
    shutil.copytree(scenario.store, store)
    path = store / "pipelines/test-keypoints2d.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), "refine": "icp"}))
    async with running_client(create_app(make_settings(store))) as c:
        models = (await c.get("/v1/models")).json()["pipelines"]
        assert {p["name"]: p["refine"] for p in models}["test-keypoints2d"] == "icp"
        assert {p["refine"] for p in models if p["name"] != "test-keypoints2d"} == {"none"}
        refined = {}
        for said in (None, "none"):
            fields = {"pipeline": "test-keypoints2d"} | ({"refine": said} if said else {})
            req = multipart(scenario, depth=False, **fields)
            req["files"]["depth"] = ("depth.png", object_depth_png(), "image/png")
            r = await c.post("/v1/pose", **req)
            assert r.status_code == 200, r.text
            refined[said] = r.json()["poses"][0]["solver"]["refined"]
        assert refined == {None: True, "none": False}
        r = await c.post(
            "/v1/pose", **multipart(scenario, depth=False, pipeline="test-keypoints2d")
        )
        assert r.status_code == 200 and r.json()["poses"][0]["solver"]["refined"] is False


async def test_object_filter_and_min_confidence(
    client: httpx.AsyncClient, scenario: Scenario
) -> None:
    r = await client.post("/v1/pose", **multipart(scenario, depth=False, objects="widget"))
    assert r.status_code == 200 and len(r.json()["poses"]) == 1
    r = await client.post("/v1/pose", **multipart(scenario, depth=False, min_confidence="0.99"))
    assert r.status_code == 200 and r.json()["poses"] == []
    r = await client.post("/v1/pose", **multipart(scenario, depth=False, objects="gizmo"))
    assert r.status_code == 400 and r.json()["field"] == "objects"


async def test_concurrent_requests_share_model_calls(
    client: httpx.AsyncClient, scenario: Scenario
) -> None:
    import asyncio

    rs = await asyncio.gather(
        *(client.post("/v1/pose", **multipart(scenario, depth=False)) for _ in range(8))
    )
    assert all(r.status_code == 200 for r in rs)
    sizes = [r.json()["batch"]["detector"] for r in rs]
    assert max(sizes) > 1  # max_batch_size is 4 in the fixture store
    assert max(sizes) <= 4


async def test_render_returns_a_png_of_the_image_size(
    client: httpx.AsyncClient, scenario: Scenario
) -> None:
    r = await client.post("/v1/pose/render", **multipart(scenario, depth=False))
    assert r.status_code == 200 and r.headers["content-type"] == "image/png"
    img = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (480, 640, 3)
    original = cv2.imdecode(np.frombuffer(scenario.rgb_png, np.uint8), cv2.IMREAD_COLOR)
    assert (img != original).any(axis=2).sum() > 200  # the cuboid was drawn
