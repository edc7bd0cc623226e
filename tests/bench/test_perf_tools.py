"""The report tooling's pieces that need no servers: target evaluation and the naive baseline."""

from __future__ import annotations

import httpx
import pytest

from benchmarks.naive_app import create_naive_app
from benchmarks.perf_markdown import evaluate_targets, geometry_targets
from service.testing.stores import Scenario


def _step(c: int, rps: float, p50: float, p99: float) -> dict:
    return {"concurrency": c, "throughput_rps": rps, "latency_ms": {"p50": p50, "p99": p99}}


def test_targets_are_judged_from_the_sections() -> None:
    r = {
        "http": {
            "sextant": [_step(1, 50, 10.0, 12.0), _step(16, 220, 80.0, 100.0)],
            "naive": [_step(1, 60, 11.0, 12.0), _step(16, 100, 150.0, 300.0)],
            "litserve": [_step(1, 40, 20.0, 25.0), _step(16, 180, 90.0, 120.0)],
        },
        "raw": [{"role": "detector", "items_per_s": 400.0},
                {"role": "detector", "items_per_s": 500.0},
                {"role": "pose", "items_per_s": 1000.0}],
        "inprocess": [{"concurrency": 1, "throughput_fps": 90.0, "p50_ms": 8.5, "mean_crops": 5.0,
                       "solve_ms_per_crop": 0.25},
                      {"concurrency": 8, "throughput_fps": 200.0, "p50_ms": 40.0, "mean_crops": 5.0,
                       "solve_ms_per_crop": 0.3}],
        "objects": [],
    }  # fmt: skip
    met = {name: (ok, detail) for name, detail, ok in evaluate_targets(r)}
    assert len(met) == 6
    lit = "peak throughput >= 1.2x LitServe's at equal or lower p99"
    naive16 = ">= 2x the naive app's throughput at concurrency 16"
    c1 = "p50 at concurrency 1 <= the naive app's and <= in-process single-frame + 2 ms"
    raw = "in-process pipeline >= 50% of the raw-model limit"
    solve = "each extra object <= 0.3 ms of solve on real model outputs"
    cost = "the default pipeline <= 60 ms per 640x480 frame at concurrency 1 (in process)"
    assert all(met[k][0] is True for k in (lit, naive16, c1, raw, solve, cost)), met
    # the raw limit: 1 / (1/500 + 5/1000) = 142.9 frames/s; 200 is 140% of it
    assert "142.9 frames/s (140%" in met[raw][1]
    r["http"]["sextant"][1]["throughput_rps"] = 200  # 1.11x LitServe, 2.0x naive
    r["http"]["sextant"][0]["latency_ms"]["p50"] = 11.5  # over naive's 11.0 and 8.5 + 2
    r["inprocess"][0]["solve_ms_per_crop"] = 0.4
    r["inprocess"][1]["throughput_fps"] = 70.0  # 49% of the limit
    r["inprocess"][0]["p50_ms"] = 61.0
    met = {name: ok for name, _, ok in evaluate_targets(r)}
    assert met[lit] is False and met[naive16] is True
    assert met[c1] is False and met[solve] is False and met[cost] is False
    r["inprocess"][0]["throughput_fps"] = 60.0
    assert {name: ok for name, _, ok in evaluate_targets(r)}[raw] is False


def test_throughput_targets_are_set_beside_the_models_ceiling() -> None:
    r = {
        "http": {
            "sextant": [_step(16, 90, 80.0, 100.0)],
            "naive": [_step(16, 100, 150.0, 300.0)],
            "litserve": [_step(16, 180, 90.0, 120.0)],
        },
        "raw": [], "inprocess": [], "objects": [],
        "ceiling": {"fps": 210.0, "one_caller_fps": 150.0, "two_callers_fps": 210.0},
    }  # fmt: skip
    met = {name: detail for name, detail, _ in evaluate_targets(r)}
    lit = met["peak throughput >= 1.2x LitServe's at equal or lower p99"]
    assert lit.endswith("needs 216.0 req/s, above the models' ceiling of 210.0 frames/s on this "
                        "machine")  # fmt: skip
    naive16 = met[">= 2x the naive app's throughput at concurrency 16"]
    assert "needs 200.0 req/s, within the models' ceiling of 210.0" in naive16


def test_the_models_ceiling_runs_both_ways_on_the_fixture_store(scenario: Scenario) -> None:
    from benchmarks.perf_inprocess import model_ceiling
    from service.runtime import Runtime
    from service.settings import Settings

    rt = Runtime(Settings.model_validate({"store": scenario.store, "batching": {"warmup": False}}))
    cap = model_ceiling(rt.pipeline("test-keypoints2d"), 2.5, 0.2)
    assert cap["one_caller_fps"] > 0 and cap["two_callers_fps"] > 0
    assert cap["fps"] == max(cap["one_caller_fps"], cap["two_callers_fps"])
    assert cap["crops_per_frame"] == 2.5 and cap["pose_batch"] == 8


def test_every_pipeline_target_is_judged_by_the_slowest_and_shown_per_stage(tmp_path) -> None:
    from benchmarks.perf_markdown import write_markdown

    rows = [
        {"pipeline": "a", "kind": "keypoints2d", "frames": 40, "p50_ms": 55.0,
         "stages_ms": {"decode": 1.0, "detect": 30.0, "pose": 20.0, "solve": 1.5}},
        {"pipeline": "b", "kind": "densepose", "frames": 30, "p50_ms": 79.5,
         "stages_ms": {"decode": 4.0, "detect": 30.0, "pose": 25.0, "solve": 2.0,
                       "refine": 9.0}},
        {"pipeline": "c", "kind": "nocs", "skipped": "no depth in the inputs"},
    ]  # fmt: skip
    r = {"http": {}, "raw": [], "inprocess": [], "objects": [], "pipelines": rows}
    name = "every pipeline <= 80 ms per frame at concurrency 1 (in process)"
    met = {n: (ok, d) for n, d, ok in evaluate_targets(r)}
    assert met[name] == (True, "slowest b p50 79.5 ms (2 pipelines, section 2)")
    rows[0]["p50_ms"] = 80.5
    met = {n: (ok, d) for n, d, ok in evaluate_targets(r)}
    assert met[name][0] is False and met[name][1].startswith("slowest a p50 80.5 ms")
    r.update(
        command="x", date="d", wall_s=1.0, store="s", store_note=None, quick=False,
        pipeline="a", kind="keypoints2d", inputs="i", frames=4, with_depth=False,
        machine={"cpu": "c", "cores": 2, "load_avg_1m": 0.1, "python": "3"},
        settings={"intra_op_threads": 2}, servers={"sextant": "s"}, bench_command="b",
        sizes=[], errors={}, targets=evaluate_targets(r),
    )  # fmt: skip
    out = tmp_path / "perf.md"
    write_markdown(r, out, tmp_path / "perf")
    text = out.read_text()
    assert "| b | densepose | 30 | 79.5 | 4.0 | – | 30.0 | 25.0 | 2.0 | 9.0 |" in text
    assert "| c | nocs | – | no depth in the inputs |" in text


def test_geometry_targets_are_read_from_bench_geometry_output() -> None:
    text = (
        "# machine: test\npnp_ransac_lm_9 58.0\nicp_2000 15609.3\n"
        "icp_2000_normals_given 10659.1\nicp_depth_2000 6889.6\nbackproject_640x480 2100.0\n"
        "# pnp_ransac_lm_9 cpu_us=57.0 min_us=50.0\n"
    )
    met = {name: (ok, detail) for name, detail, ok in geometry_targets(text)}
    assert met["PnP-RANSAC+LM (9 points, 1 px noise) <= 60 us"] == (True, "58.0 us")
    ok, detail = met["ICP (2,000 points, point-to-plane) <= 10 ms"]
    assert ok and detail.startswith("6.9 ms against the depth image") and "10.7 ms" in detail
    assert met["back-projection of a full 640x480 frame <= 2 ms"] == (False, "2.10 ms")
    assert geometry_targets(None) == [] and geometry_targets("(exit 1)\nboom") == []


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
