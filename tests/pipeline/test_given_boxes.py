"""Detections from the caller (``boxes``) and the ``size_m`` option, on the fixture store."""

from __future__ import annotations

import json

import httpx
import numpy as np
import pytest

from service.client.encoding import pose_form_fields
from service.testing.stores import Scenario
from tests.api.test_errors import form, json_body

PIPELINES = ("test-keypoints2d", "test-vectorfield")


def boxes_field(*boxes: list[float], obj: int | str = "widget") -> str:
    return json.dumps([{"bbox_xyxy": list(map(float, b)), "object": obj} for b in boxes])


@pytest.mark.parametrize("pipeline", PIPELINES)
async def test_given_boxes_skip_the_detector_and_give_its_poses(
    client: httpx.AsyncClient, scenario: Scenario, pipeline: str
) -> None:
    detected = await client.post("/v1/pose", **form(scenario, pipeline=pipeline))
    box = scenario.box_xyxy.tolist()
    given = await client.post(
        "/v1/pose", **form(scenario, pipeline=pipeline, boxes=boxes_field(box))
    )
    assert detected.status_code == given.status_code == 200, given.text
    (a,), (b,) = detected.json()["poses"], given.json()["poses"]
    assert b["detection_score"] == 1.0 and a["detection_score"] < 1.0
    np.testing.assert_allclose(b["bbox_xyxy"], box, atol=0.01)
    np.testing.assert_allclose(b["rotation"], a["rotation"], atol=1e-6)
    np.testing.assert_allclose(b["translation_m"], a["translation_m"], atol=1e-6)
    body = given.json()
    assert body["batch"]["detector"] == 0 and body["timings_ms"]["detect"] == 0.0


async def test_many_boxes_go_to_the_pose_model_in_one_batch(
    client: httpx.AsyncClient, scenario: Scenario
) -> None:
    box = scenario.box_xyxy.tolist()
    r = await client.post("/v1/pose", **form(scenario, boxes=boxes_field(box, box, box)))
    assert r.status_code == 200, r.text
    body = r.json()
    assert len(body["poses"]) == 3
    assert body["batch"]["pose"] == [3]


async def test_the_json_body_takes_boxes_as_an_array(
    client: httpx.AsyncClient, scenario: Scenario
) -> None:
    boxes = [{"bbox_xyxy": scenario.box_xyxy.tolist(), "object": 7}]
    r = await client.post("/v1/pose", json=json_body(scenario, boxes=boxes))
    assert r.status_code == 200, r.text
    (pose,) = r.json()["poses"]
    assert pose["detection_score"] == 1.0 and pose["object_id"] == 7


async def test_the_client_encodes_boxes_and_size(scenario: Scenario) -> None:
    fields = pose_form_fields(
        scenario.camera, boxes=[{"bbox_xyxy": (1, 2, 30, 40), "object": "widget"}], size_m=0.1
    )
    assert json.loads(fields["boxes"]) == [
        {"bbox_xyxy": [1.0, 2.0, 30.0, 40.0], "object": "widget"}
    ]
    assert fields["size_m"] == "0.1"


@pytest.mark.parametrize(
    ("boxes", "field"),
    [
        (boxes_field([10, 10, 50, 50], obj="gadget"), "boxes.0.object"),
        (boxes_field([10, 10, 50, 50], obj=99), "boxes.0.object"),
        (boxes_field([10, 10, 50, 50], [600, 10, 700, 50]), "boxes.1.bbox_xyxy"),
        (boxes_field([50, 10, 10, 50]), "boxes.0.bbox_xyxy"),
        (boxes_field([-1, 10, 50, 50]), "boxes.0.bbox_xyxy"),
        (boxes_field([10, 10, 50]), "boxes.0.bbox_xyxy"),
        ('[{"bbox_xyxy": [10, 10, NaN, 50], "object": 7}]', "boxes.0.bbox_xyxy.2"),
        ('[{"bbox_xyxy": [10, 10, 50, 50], "object": 7, "score": 1}]', "boxes.0.score"),
        ('{"bbox_xyxy": [10, 10, 50, 50]}', "boxes"),
        ("not json", "boxes"),
        (boxes_field(*[[10, 10, 50, 50]] * 51), "boxes"),  # over limits.max_detections (50)
    ],
)
async def test_bad_boxes_are_422_naming_the_field(
    client: httpx.AsyncClient, scenario: Scenario, boxes: str, field: str
) -> None:
    r = await client.post("/v1/pose", **form(scenario, boxes=boxes))
    assert r.status_code == 422, r.text
    assert r.json()["field"] == field, r.json()


async def test_size_m_needs_a_category_level_pipeline(
    client: httpx.AsyncClient, scenario: Scenario
) -> None:
    r = await client.post("/v1/pose", json=json_body(scenario, size_m=0.1))
    assert r.status_code == 400, r.text
    assert r.json()["field"] == "size_m"
