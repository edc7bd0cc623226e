"""The sextant CLI: models check on good and bad stores, settings from env and file."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from service.cli import build_parser, main
from service.settings import load_settings
from service.testing.stores import Scenario


def test_models_check_ok(scenario: Scenario, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["models", "check", str(scenario.store)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["default_pipeline"] == "test-keypoints2d"
    assert out["pipelines"]["test-nocs"]["kind"] == "nocs"


def test_models_check_names_the_bad_field(
    scenario: Scenario, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store = tmp_path / "s"
    shutil.copytree(scenario.store, store)
    m = store / "models/det/manifest.json"
    data = json.loads(m.read_text())
    data["preprocess"]["input_size"] = [2, 2]
    m.write_text(json.dumps(data))
    assert main(["models", "check", str(store)]) == 1
    err = capsys.readouterr().err
    assert "INVALID" in err and "manifest.json" in err and "input_size" in err


def test_eval_and_bench_are_always_subcommands() -> None:
    from service.eval.cli import main_eval

    parser = build_parser()
    args = parser.parse_args(["eval", "--dataset", "d", "--score", "r.csv"])
    assert args.func is main_eval
    args = parser.parse_args(["bench", "--url", "http://127.0.0.1:9"])
    assert args.func.__module__ == "service.bench.cli"


def test_settings_sources(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = tmp_path / "sextant.toml"
    cfg.write_text(
        "port = 9001\n[limits]\nmax_pixels = 1234\n[batching.per_model.det]\nmax_batch_size = 2\n"
    )
    monkeypatch.setenv("SEXTANT_LIMITS__MAX_DETECTIONS", "7")
    s = load_settings(cfg, host="0.0.0.0")
    assert (s.host, s.port, s.limits.max_pixels, s.limits.max_detections) == (
        "0.0.0.0",
        9001,
        1234,
        7,
    )
    assert s.batching.per_model == {"det": {"max_batch_size": 2}}
    monkeypatch.setenv("SEXTANT_PORT", "9002")
    assert load_settings(cfg).port == 9002  # env beats the file
    assert load_settings(cfg, port=9003).port == 9003  # flags beat env


def test_default_threads_follow_the_affinity_mask() -> None:
    import os

    from service.cpus import available_cpus

    assert 1 <= available_cpus() <= len(os.sched_getaffinity(0))
    assert load_settings().onnx.intra_op_threads == available_cpus()


def test_cgroup_quota_caps_the_count(tmp_path: Path) -> None:
    from service.cpus import available_cpus

    (tmp_path / "cpu.max").write_text("150000 100000\n")
    assert available_cpus(tmp_path) == min(2, available_cpus())
    (tmp_path / "cpu.max").write_text("max 100000\n")
    assert available_cpus(tmp_path) == available_cpus()
