"""The load generator and its report, through a mock transport (no server, no timing asserts)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest

from service.api.metrics import ServiceMetrics
from service.bench.cli import parse_duration
from service.bench.inputs import load_inputs
from service.bench.loadgen import StepConfig, parse_histogram, run_step
from service.bench.report import format_table, summarise_step, write_report


class FakeServer:
    """Answers /v1/pose like the service (every 5th with a 503) and serves /metrics."""

    def __init__(self) -> None:
        self.metrics = ServiceMetrics()
        self.calls = 0

    def __call__(self, request: httpx.Request) -> httpx.Response:
        if request.url.path == "/metrics":
            return httpx.Response(200, content=self.metrics.render())
        self.calls += 1
        if self.calls % 5 == 0:
            return httpx.Response(503, json={"status": 503}, headers={"Retry-After": "1"})
        self.metrics.on_batch("det", 2, 0.001)
        self.metrics.on_batch("pose", 3, 0.001)
        return httpx.Response(200, json={
            "poses": [{}],
            "timings_ms": {"queue_wait": 1.0, "detect": 2.0, "pose": 3.0, "solve": 0.5,
                           "decode": 0.2, "total": 7.0},
            "batch": {"detector": 2, "pose": [3]},
        })  # fmt: skip


def test_durations() -> None:
    assert parse_duration("20s") == 20.0 and parse_duration("500ms") == 0.5
    assert parse_duration("1.5m") == 90.0 and parse_duration("3") == 3.0


def test_histogram_from_service_metrics() -> None:
    m = ServiceMetrics()
    m.on_batch("det", 4, 0.01)
    m.on_batch("det", 1, 0.01)
    h = parse_histogram(m.render().decode(), "sextant_inference_batch_size")
    assert h["det"]["count"] == 2 and h["det"]["sum"] == 5
    assert h["det"]["buckets"]["1.0"] == 1 and h["det"]["buckets"]["+Inf"] == 2


@pytest.mark.parametrize("rate", [None, 500.0])
async def test_step_is_bounded_and_summarised(
    inputs_dir: Path, tmp_path: Path, rate: float | None
) -> None:
    server = FakeServer()
    cfg = StepConfig(concurrency=4, duration_s=30.0, rate=rate, max_requests=20, seed=1)
    run = await run_step("http://bench.test", load_inputs(inputs_dir), cfg, progress=None,
                         transport=httpx.MockTransport(server))  # fmt: skip
    assert len(run.samples) == 20
    step = summarise_step(run)
    assert step["ok"] == 16 and step["errors"] == {"503": 4}
    assert step["server_median_ms"]["model"] == 5.0 and step["server_median_ms"]["solve"] == 0.5
    assert step["batch_from_responses"]["detector"] == {"2": 16}
    assert step["batch_from_metrics"]["pose"]["mean_batch"] == 3.0
    assert step["batch_from_metrics"]["det"]["calls"] == 16
    assert set(step["latency_ms"]) >= {"p50", "p90", "p95", "p99"}
    assert "| 4 |" in format_table([step])
    report = {"mode": "open" if rate else "closed", "steps": [step, step]}
    paths = write_report(report, tmp_path / "out")
    assert json.loads(paths["json"].read_text())["steps"][0]["ok"] == 16
    png = cv2.imdecode(np.frombuffer(paths["png"].read_bytes(), np.uint8), cv2.IMREAD_COLOR)
    assert png is not None and png.shape[1] > png.shape[0]


async def test_transport_errors_are_counted(inputs_dir: Path) -> None:
    def refuse(request: httpx.Request) -> httpx.Response:
        raise httpx.ConnectError("refused", request=request)

    cfg = StepConfig(concurrency=2, duration_s=30.0, max_requests=6)
    run = await run_step("http://bench.test", load_inputs(inputs_dir), cfg, progress=None,
                         transport=httpx.MockTransport(refuse))  # fmt: skip
    step = summarise_step(run)
    assert step["ok"] == 0 and step["errors"] == {"ConnectError": 6} and step["latency_ms"] is None
    assert step["batch_from_metrics"] is None
