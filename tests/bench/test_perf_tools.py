"""The report tooling's pieces that need no servers: target evaluation and the naive baseline."""

from __future__ import annotations

import httpx
import pytest

from benchmarks.naive_app import create_naive_app
from benchmarks.perf_markdown import evaluate_targets
from service.testing.stores import Scenario


def _step(c: int, rps: float, p50: float, p99: float) -> dict:
    return {"concurrency": c, "throughput_rps": rps, "latency_ms": {"p50": p50, "p99": p99}}


def test_targets_are_judged_from_the_sections() -> None:
    r = {
        "http": {
            "sextant": [_step(1, 50, 10.0, 12.0), _step(16, 190, 80.0, 100.0)],
            "naive": [_step(1, 60, 8.0, 9.0), _step(16, 100, 150.0, 300.0)],
            "litserve": [_step(1, 40, 20.0, 25.0), _step(16, 180, 90.0, 120.0)],
        },
        "inprocess": [{"concurrency": 1, "throughput_fps": 90.0, "p50_ms": 8.0},
                      {"concurrency": 8, "throughput_fps": 200.0, "p50_ms": 40.0}],
        "objects": [{"objects": 1, "solve_ms": 0.3}, {"objects": 8, "solve_ms": 2.4}],
    }  # fmt: skip
    met = {name: ok for name, _, ok in evaluate_targets(r)}
    assert len(met) == 5
    assert met["service throughput at saturation >= 90% of in-process batched"] is True
    assert met[">= 1.5x the naive baseline at concurrency 16"] is True
    assert met[">= LitServe's throughput at equal or lower p99"] is True
    assert met["p50 at concurrency 1 <= in-process single-frame latency + 3 ms"] is True
    assert met["each extra object per image costs <= 0.5 ms of solve time"] is True
    r["objects"][1]["solve_ms"] = 8.0
    r["http"]["sextant"][1]["throughput_rps"] = 120
    met = {name: ok for name, _, ok in evaluate_targets(r)}
    assert met["each extra object per image costs <= 0.5 ms of solve time"] is False
    assert met[">= LitServe's throughput at equal or lower p99"] is False


@pytest.mark.parametrize("kind", ["keypoints2d", "keypoints3d"])
async def test_naive_baseline_answers_like_the_service(scenario: Scenario, kind: str) -> None:
    app = create_naive_app(scenario.store, f"test-{kind}")
    transport = httpx.ASGITransport(app=app)
    async with httpx.AsyncClient(transport=transport, base_url="http://naive.test") as c:
        files = {"rgb": ("a.png", scenario.rgb_png, "image/png"),
                 "depth": ("d.png", scenario.depth_png, "image/png")}  # fmt: skip
        r = await c.post("/v1/pose", files=files, data={"camera": '{"fx": 572.4114, '
                         '"fy": 573.57043, "cx": 325.2611, "cy": 242.04899}'})  # fmt: skip
        assert r.status_code == 200, r.text
        body = r.json()
        assert len(body["poses"]) == 1 and body["batch"] == {"detector": 1, "pose": [1]}
        z_mm = body["poses"][0]["translation_m"][2] * 1000.0
        assert abs(z_mm - scenario.t_cam_from_obj_mm[2]) < 2.0
        bad = await c.post("/v1/pose", files={"rgb": ("a.png", b"junk", "image/png")},
                           data={"camera": "{}"})  # fmt: skip
        assert bad.status_code == 400
