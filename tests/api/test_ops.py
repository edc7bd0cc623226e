"""Models listing, health, readiness, metrics, request ids, the committed OpenAPI spec."""

from __future__ import annotations

import asyncio
import json
import threading
from pathlib import Path

import httpx
import yaml

from service.api.app import create_app, openapi_spec
from service.store.loader import onnx_session_factory
from service.testing.stores import Scenario
from tests.conftest import make_settings

ROOT = Path(__file__).resolve().parents[2]


async def test_models_lists_pipelines_models_and_objects(client: httpx.AsyncClient) -> None:
    r = await client.get("/v1/models")
    assert r.status_code == 200
    body = r.json()
    assert body["default_pipeline"] == "test-keypoints2d"
    names = {p["name"] for p in body["pipelines"]}
    assert "test-nocs" in names
    one = await client.get("/v1/models/test-densepose")
    p = one.json()
    assert p["kind"] == "densepose" and p["needs_depth"] is True
    assert p["pose_model"]["batching"] == {
        "max_batch_size": 4,
        "max_delay_ms": 2.0,
        "queue_size": 64,
    }
    assert p["pose_model"]["input_size"] == [64, 64]
    assert p["objects"] == [
        {
            "id": 7,
            "name": "widget",
            "diameter_mm": p["objects"][0]["diameter_mm"],
            "symmetric": False,
            "max_instances": None,
            "scale_axis": None,
            "default_size_m": None,
        }
    ]


async def test_health_and_readiness_during_warm_up(scenario: Scenario) -> None:
    gate = threading.Event()
    real = onnx_session_factory(1, 1)

    class Gated:  # a model whose first calls (the warm-up) wait for the gate
        def __init__(self, path):
            self.inner = real(path)
            self.inputs, self.outputs = self.inner.inputs, self.inner.outputs

        def run(self, feeds):
            gate.wait(10)
            return self.inner.run(feeds)

    app = create_app(make_settings(scenario.store), session_factory=Gated)
    transport = httpx.ASGITransport(app=app)
    client = httpx.AsyncClient(transport=transport, base_url="http://t")
    async with client as c, app.router.lifespan_context(app):  # up, warming up
        assert (await c.get("/healthz")).status_code == 200
        r = await c.get("/readyz")
        assert r.status_code == 503 and "retry-after" in r.headers
        r = await c.post(
            "/v1/pose",
            files={"rgb": ("a.png", scenario.rgb_png, "image/png")},
            data={"camera": json.dumps(scenario.camera)},
        )
        assert r.status_code == 503 and "retry-after" in r.headers
        gate.set()
        await app.state.runtime.wait_ready()
        assert (await c.get("/readyz")).json() == {"status": "ready"}


async def test_metrics_after_a_request(client: httpx.AsyncClient, scenario: Scenario) -> None:
    files = {"rgb": ("a.png", scenario.rgb_png, "image/png")}
    await asyncio.gather(
        *(
            client.post("/v1/pose", files=files, data={"camera": json.dumps(scenario.camera)})
            for _ in range(3)
        )
    )
    text = (await client.get("/metrics")).text
    for name in (
        "sextant_requests_total",
        "sextant_request_duration_seconds_bucket",
        "sextant_stage_duration_seconds_bucket",
        "sextant_inference_queue_depth",
        "sextant_inference_batch_size_bucket",
        "sextant_inference_compute_duration_seconds",
        "sextant_inference_exec_count_total",
    ):
        assert name in text, name
    assert 'route="/v1/pose",status="200"' in text


async def test_request_id_is_propagated(client: httpx.AsyncClient, scenario: Scenario) -> None:
    r = await client.post(
        "/v1/pose",
        files={"rgb": ("a.png", scenario.rgb_png, "image/png")},
        data={"camera": json.dumps(scenario.camera)},
        headers={"X-Request-ID": "abc-123"},
    )
    assert r.headers["x-request-id"] == "abc-123" and r.json()["request_id"] == "abc-123"
    r = await client.get("/healthz", headers={"X-Request-ID": "bad id with spaces"})
    assert r.headers["x-request-id"] != "bad id with spaces"


def test_committed_openapi_matches_the_app() -> None:
    committed = yaml.safe_load((ROOT / "openapi.yaml").read_text())
    assert committed == json.loads(json.dumps(openapi_spec())), (
        "openapi.yaml is stale: run `python -m service.api.spec > openapi.yaml`"
    )
