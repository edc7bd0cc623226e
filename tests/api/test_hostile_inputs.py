"""The second hostile battery, by class: inputs that reached a 500 (deep JSON, huge numbers,
non-HTTP redirects, a client leaving mid-body, extreme finite values), refusals that said too
much, and one rule for both body forms. Each case is a 4xx problem naming its field, or a 200
whose numbers are all finite."""

from __future__ import annotations

import asyncio
import io
import json
import math
from typing import Any

import httpx
import numpy as np
import pytest

from service.api.app import create_app
from service.io.fetch import UrlFetcher
from service.testing.stores import KINDS, Scenario
from tests.api.asgi import pose_scope, sent_by
from tests.api.test_errors import assert_problem, form, json_body
from tests.conftest import make_settings, running_client

DEEP = "[" * 100_000 + "]" * 100_000
HUGE = "9" * 400  # beyond float64
LONG = "9" * 5000  # beyond Python's 4,300-digit int conversion


def _post_json_text(text: str) -> dict[str, Any]:
    return {"content": text.encode(), "headers": {"content-type": "application/json"}}


def _camera_text(scenario: Scenario, fx: str) -> str:
    cam = {**scenario.camera, "fx": 0}
    return json.dumps(cam).replace('"fx": 0', f'"fx": {fx}')


def _all_finite(value: Any) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(_all_finite(v) for v in value.values())
    if isinstance(value, list):
        return all(_all_finite(v) for v in value)
    return True


# --- 4: inputs that reached a 500 ---------------------------------------------------------


async def test_json_nested_100000_deep_is_400(
    client: httpx.AsyncClient, scenario: Scenario
) -> None:
    assert_problem(await client.post("/v1/pose", **_post_json_text(DEEP)), 400, "body")
    # deep inside the camera, in the JSON body and in the multipart field
    body = json.dumps(json_body(scenario)).replace(json.dumps(scenario.camera), DEEP)
    assert_problem(await client.post("/v1/pose", **_post_json_text(body)), 400, "body")
    assert_problem(await client.post("/v1/pose", **form(scenario, camera=DEEP)), 400, "camera")
    shallower = '{"fx": ' + "[" * 500 + "]" * 500 + "}"
    r = await client.post("/v1/pose", **form(scenario, camera=shallower))
    assert_problem(r, 400)


@pytest.mark.parametrize("digits", [HUGE, LONG, "-" + HUGE, "1e400", HUGE + ".5"])
async def test_numbers_beyond_range_in_the_camera_are_400(
    client: httpx.AsyncClient, scenario: Scenario, digits: str
) -> None:
    cam = _camera_text(scenario, digits)
    assert_problem(await client.post("/v1/pose", **form(scenario, camera=cam)), 400, "camera.fx")
    body = json.dumps(json_body(scenario)).replace(json.dumps(scenario.camera), cam)
    assert_problem(await client.post("/v1/pose", **_post_json_text(body)), 400, "camera.fx")


@pytest.mark.parametrize("digits", [HUGE, LONG])
async def test_numbers_beyond_range_in_the_objects_and_options_are_422(
    client: httpx.AsyncClient, scenario: Scenario, digits: str
) -> None:
    base = json.dumps(json_body(scenario))[:-1]
    for text, field in (
        (base + f', "objects": [{digits}]}}', "objects.0"),
        (base + f', "min_confidence": {digits}}}', "min_confidence"),
        (base + f', "max_detections": {digits}}}', "max_detections"),
        (base + f', "timeout_ms": {digits}}}', "timeout_ms"),
    ):
        assert_problem(await client.post("/v1/pose", **_post_json_text(text)), 422, field)
    for fields, field in (
        ({"objects": f"[{digits}]"}, "objects.0"),
        ({"objects": digits}, "objects"),  # a name of 400+ characters
        ({"max_detections": digits}, "max_detections"),
        ({"timeout_ms": digits}, "timeout_ms"),
    ):
        assert_problem(await client.post("/v1/pose", **form(scenario, **fields)), 422, field)


async def test_nan_and_infinity_literals_are_422(
    client: httpx.AsyncClient, scenario: Scenario
) -> None:
    base = json.dumps(json_body(scenario))[:-1]
    for literal in ("NaN", "Infinity", "-Infinity"):
        r = await client.post(
            "/v1/pose", **_post_json_text(base + f', "min_confidence": {literal}}}')
        )
        assert_problem(r, 422, "min_confidence")
        r = await client.post("/v1/pose", **form(scenario, min_confidence=literal))
        assert_problem(r, 422, "min_confidence")


async def test_a_redirect_to_a_non_http_scheme_is_400(scenario: Scenario) -> None:
    def handler(request: httpx.Request) -> httpx.Response:
        return httpx.Response(302, headers={"Location": "data:image/png;base64,AAAA"})

    fetcher = UrlFetcher(
        resolver=lambda host: ["93.184.215.14"], transport=httpx.MockTransport(handler)
    )
    app = create_app(make_settings(scenario.store, batching={"warmup": False}), fetcher=fetcher)
    async with running_client(app) as c:
        body = {"rgb_url": "http://images.example.com/x.png", "camera": scenario.camera}
        r = await c.post("/v1/pose", json=body)
    assert "not an http(s) URL" in assert_problem(r, 400, "rgb_url")["detail"]


async def _send_then_vanish(app: Any, content: bytes, content_type: str) -> list[dict[str, Any]]:
    """One ASGI call whose client sends half its body, then disconnects."""
    half = content[: len(content) // 2]
    scope = pose_scope(
        [
            (b"content-type", content_type.encode()),
            (b"content-length", str(len(content)).encode()),
        ]
    )
    step = 0

    async def receive() -> dict[str, Any]:
        nonlocal step
        step += 1
        if step == 1:
            return {"type": "http.request", "body": half, "more_body": True}
        return {"type": "http.disconnect"}

    return await sent_by(app, scope, receive)


async def test_a_client_dropping_mid_body_is_a_499_not_a_500(
    scenario: Scenario, caplog: pytest.LogCaptureFixture
) -> None:
    app = create_app(make_settings(scenario.store, batching={"warmup": False}))
    req = httpx.Request("POST", "http://x/v1/pose", **form(scenario))
    multipart = (req.read(), req.headers["content-type"])
    as_json = (json.dumps(json_body(scenario)).encode(), "application/json")
    async with running_client(app):
        for content, ctype in (multipart, as_json):
            sent = await _send_then_vanish(app, content, ctype)
            assert sent[0]["status"] == 499, sent
    assert not [r for r in caplog.records if r.levelname == "ERROR"]
    assert 'status="499"} 2.0' in app.state.metrics.render().decode()


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()


@pytest.mark.parametrize("kind", KINDS)
async def test_extreme_finite_values_are_4xx_or_a_finite_200(
    client: httpx.AsyncClient, scenario: Scenario, kind: str
) -> None:
    h, w = 480, 640
    cases: list[tuple[dict[str, Any], bytes, str | None]] = [
        ({}, _npy(np.full((h, w), 1e35, np.float32)), None),  # 1e35 m: no depth at all
        ({}, _npy(np.full((h, w), 3e38, np.float32)), None),
        ({"fx": 1e-300, "fy": 1e-300}, scenario.depth_png, "camera.fx"),
        ({"fx": 1e300}, scenario.depth_png, "camera.fx"),
        ({"depth_scale": 1e300}, scenario.depth_png, "camera.depth_scale"),
        ({"depth_scale": 1e-300}, scenario.depth_png, "camera.depth_scale"),
    ]
    for camera_change, depth, field in cases:
        for refine in ("none", "icp"):
            f = form(scenario, camera={**scenario.camera, **camera_change}, refine=refine)
            f["files"]["depth"] = ("depth", depth, "application/octet-stream")
            f["data"]["pipeline"] = f"test-{kind}"
            r = await client.post("/v1/pose", **f)
            if field is not None:
                assert_problem(r, 400, field)
            else:
                assert r.status_code == 200, r.text
                assert "NaN" not in r.text and "Infinity" not in r.text
                assert _all_finite(r.json()) and all(
                    p["translation_m"] is not None for p in r.json()["poses"]
                )


# --- 5: refusals that say too much -------------------------------------------------------


async def test_errors_echo_a_bounded_piece_of_the_input(
    client: httpx.AsyncClient, scenario: Scenario
) -> None:
    eight_mb = "p" * (8 * 1024 * 1024)
    for r, status in (
        (await client.post("/v1/pose", **form(scenario, pipeline=eight_mb)), 404),
        (await client.post("/v1/pose", json=json_body(scenario, pipeline=eight_mb)), 404),
        (await client.post("/v1/pose", json=json_body(scenario, **{eight_mb: 1})), 422),
        (await client.post("/v1/pose", **form(scenario, objects="x" * 60 + ",y" * 200)), 400),
        (await client.post("/v1/pose", **form(scenario, camera={"k" * 100_000: 1})), 400),
        (await client.get("/v1/models/" + "m" * 50_000), 404),
        (await client.post("/v1/pose", **form(scenario, refine="r" * 100_000)), 422),
    ):
        body = assert_problem(r, status)
        assert len(r.content) < 2500, (status, len(r.content))
        assert len(body.get("field") or "") <= 131


# --- 8: one rule for both body forms -----------------------------------------------------


@pytest.mark.parametrize(
    ("field", "json_value", "form_text"),
    [
        ("max_detections", "5", '"5"'),  # a number as a string
        ("max_detections", True, "true"),  # a number as a boolean
        ("timeout_ms", 1000.5, "1000.5"),  # an integer with a fraction
        ("min_confidence", "0.5", '"0.5"'),
        ("min_confidence", False, "false"),
        ("objects", [], "[]"),  # leave it out for all objects
        ("objects", ["", "1"], ",,,"),  # empty entries
        ("objects", [True], "[true]"),
        ("refine", 1, None),  # the form's text is always a string
    ],
)
async def test_both_body_forms_refuse_the_same_option_values(
    client: httpx.AsyncClient,
    scenario: Scenario,
    field: str,
    json_value: Any,
    form_text: str | None,
) -> None:
    r = await client.post("/v1/pose", json=json_body(scenario, **{field: json_value}))
    by_json = assert_problem(r, 422)
    assert (by_json["field"] or "").split(".")[0] == field, by_json
    if form_text is not None:
        r = await client.post("/v1/pose", **form(scenario, **{field: form_text}))
        by_form = assert_problem(r, 422)
        assert (by_form["field"] or "").split(".")[0] == field, by_form


async def test_the_same_option_values_are_taken_by_both_forms(
    client: httpx.AsyncClient, scenario: Scenario
) -> None:
    good = {"max_detections": 5, "timeout_ms": 5000, "min_confidence": 0.25, "objects": [7]}
    assert (await client.post("/v1/pose", json=json_body(scenario, **good))).status_code == 200
    text = {"max_detections": "5", "timeout_ms": "5000", "min_confidence": "0.25", "objects": "7"}
    assert (await client.post("/v1/pose", **form(scenario, **text))).status_code == 200
    as_list = {"objects": "[7]", "min_confidence": "1e-1", "pipeline": ""}  # empty: absent
    assert (await client.post("/v1/pose", **form(scenario, **as_list))).status_code == 200


async def test_duplicate_fields_and_option_files_are_422(
    client: httpx.AsyncClient, scenario: Scenario
) -> None:
    files = [
        ("rgb", ("a.png", scenario.rgb_png, "image/png")),
        ("camera", (None, json.dumps(scenario.camera))),
        ("pipeline", (None, "test-keypoints2d")),
        ("pipeline", (None, "test-keypoints3d")),
    ]
    assert_problem(await client.post("/v1/pose", files=files), 422, "pipeline")
    files = [*files[:2], ("rgb", ("b.png", scenario.rgb_png, "image/png"))]
    assert_problem(await client.post("/v1/pose", files=files), 422, "rgb")
    as_file = form(scenario)
    as_file["files"]["max_detections"] = ("n.txt", b"5", "text/plain")
    assert_problem(await client.post("/v1/pose", **as_file), 422, "max_detections")
    dup_json = json.dumps(json_body(scenario))[:-1] + ', "refine": "none", "refine": "icp"}'
    assert_problem(await client.post("/v1/pose", **_post_json_text(dup_json)), 422, "refine")
    dup_cam = _camera_text(scenario, '1, "fx": 2')
    r = await client.post("/v1/pose", **form(scenario, camera=dup_cam))
    assert_problem(r, 400, "camera.fx")


async def test_a_request_running_when_the_grace_ends_gets_a_problem(scenario: Scenario) -> None:
    """uvicorn cancels what still runs when the shutdown grace is over; the client gets a
    503 problem document (with its request id) instead of a plain-text 500."""
    app = create_app(make_settings(scenario.store, batching={"warmup": False}))
    req = httpx.Request("POST", "http://x/v1/pose", **form(scenario))
    content = req.read()
    sent: list[dict[str, Any]] = []
    started = asyncio.Event()

    async def receive() -> dict[str, Any]:
        if not started.is_set():
            started.set()
            return {"type": "http.request", "body": content, "more_body": False}
        await asyncio.sleep(3600)  # the client stays
        raise AssertionError

    async def send(message: dict[str, Any]) -> None:
        sent.append(message)

    scope = pose_scope([(b"content-type", req.headers["content-type"].encode())])
    async with running_client(app):
        pose = app.state.runtime.workers["pose-keypoints2d"]
        release = asyncio.Event()
        real_submit = pose.submit_many

        async def stuck(*args: Any, **kwargs: Any) -> Any:
            await release.wait()
            return await real_submit(*args, **kwargs)

        pose.submit_many = stuck  # type: ignore[method-assign]
        task = asyncio.ensure_future(app(scope, receive, send))
        await started.wait()
        await asyncio.sleep(0.3)  # decoded, detected, waiting for the pose model
        task.cancel(msg="Task cancelled, timeout graceful shutdown exceeded")
        with pytest.raises(asyncio.CancelledError):
            await task
    start, body = sent[0], sent[1]
    assert start["status"] == 503
    headers = dict(start["headers"])
    assert headers[b"content-type"].startswith(b"application/problem+json")
    assert b"retry-after" in headers and b"x-request-id" in headers
    assert json.loads(body["body"])["type"] == "/problems/shutting-down"
