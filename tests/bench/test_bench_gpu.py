"""benchmarks/bench_gpu.py: one clean "skipped" line without CUDA, its target row and markdown,
and the measurement itself (run here on the CPU provider, the fixture store, tiny budgets)."""

from __future__ import annotations

import argparse
import stat
from pathlib import Path

import onnxruntime as ort
import pytest

from benchmarks import bench_gpu
from benchmarks.perf_markdown import evaluate_targets
from service.testing.stores import Scenario

SKIP = (
    "GPU section skipped: CUDAExecutionProvider not available "
    "(providers: AzureExecutionProvider, CPUExecutionProvider)"
)


@pytest.fixture
def no_cuda(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(
        ort, "get_available_providers", lambda: ["AzureExecutionProvider", "CPUExecutionProvider"]
    )


def test_without_cuda_it_prints_one_line_and_exits_0(
    no_cuda: None, capsys: pytest.CaptureFixture[str]
) -> None:
    assert bench_gpu.main(["--store", "does-not-exist"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines() == [SKIP]


async def test_the_report_section_and_target_say_skipped(no_cuda: None, tmp_path: Path) -> None:
    g = await bench_gpu.gpu_section(tmp_path, None, [], argparse.Namespace())
    assert g["skipped"] == SKIP
    name, detail, met = bench_gpu.gpu_target(g)
    assert name == bench_gpu.TARGET and met is None and detail.startswith("skipped: ")
    md = "\n".join(bench_gpu.gpu_markdown(g, "python benchmarks/perf_report.py"))
    assert md.startswith("## GPU") and SKIP in md and "onnxruntime-gpu==" in md
    targets = evaluate_targets({"http": {}, "inprocess": [], "objects": [], "gpu": g})
    assert targets == [(name, detail, None)]


def _figures(fps: float) -> dict:
    return {
        "gpu": "NVIDIA H100 80GB HBM3",
        "provider": "CUDAExecutionProvider",
        "device_id": 0,
        "pipeline": "lmo-rgb",
        "raw": [
            {"model": "lmo-kp2d", "role": "pose", "batch": 32, "calls": 9, "ms_per_call": 2.5,
             "items_per_s": 12800.0},
        ],
        "inprocess": [
            {"concurrency": 1, "frames": 50, "throughput_fps": fps / 4, "p50_ms": 4.0,
             "p99_ms": 6.0, "mean_det_batch": 1.0},
            {"concurrency": 32, "frames": 900, "throughput_fps": fps, "p50_ms": 40.0,
             "p99_ms": 60.0, "mean_det_batch": 7.5},
        ],
    }  # fmt: skip


@pytest.mark.parametrize(("fps", "met"), [(250.0, True), (120.0, False)])
def test_the_target_is_judged_from_the_best_frames_per_second(fps: float, met: bool) -> None:
    name, detail, ok = bench_gpu.gpu_target(_figures(fps))
    assert ok is met
    assert f"{fps:.1f} frames/s at 32 in flight" in detail and "H100" in detail
    md = "\n".join(bench_gpu.gpu_markdown(_figures(fps), "python benchmarks/bench_gpu.py"))
    assert "| lmo-kp2d | pose | 32 | 2.50 | 12800.0 |" in md
    assert f"**{'met' if met else 'not met'}**" in md


def test_gpu_name_from_nvidia_smi(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PATH", str(tmp_path))
    assert bench_gpu.gpu_name() is None
    smi = tmp_path / "nvidia-smi"
    smi.write_text("#!/bin/sh\necho 'NVIDIA H100 80GB HBM3'\necho 'NVIDIA A10'\n")
    smi.chmod(smi.stat().st_mode | stat.S_IXUSR)
    assert bench_gpu.gpu_name() == "NVIDIA H100 80GB HBM3"
    assert bench_gpu.gpu_name(1) == "NVIDIA A10"


async def test_the_measurement_runs_on_any_provider(scenario: Scenario) -> None:
    """The CUDA run's code path, on the CPU provider and the fixture store's tiny graphs."""
    a = argparse.Namespace(budget=0.01, duration=0.1, warmup=0.02, inproc=[2])
    frames = [(scenario.rgb_png, scenario.depth_png, scenario.camera)]
    g = await bench_gpu.measure(scenario.store, "test-keypoints2d", frames, a, provider="cpu")
    assert g["provider"] == "CPUExecutionProvider" and g["pipeline"] == "test-keypoints2d"
    assert {(r["role"], r["batch"]) for r in g["raw"]} == {
        (role, b) for role in ("detector", "pose") for b in (1, 8, 32)
    }
    assert g["inprocess"][0]["concurrency"] == 2 and g["inprocess"][0]["frames"] > 0
