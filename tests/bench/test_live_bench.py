"""``sextant bench`` for a few seconds against a live server on the fixture store."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from service.cli import main

pytestmark = pytest.mark.live


def test_bench_against_a_live_server(
    live_url: str, inputs_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "report"
    code = main(["bench", "--url", live_url, "--inputs", str(inputs_dir), "--concurrency", "1,4",
                 "--duration", "1.5s", "--warmup", "0.5s", "--out", str(out)])  # fmt: skip
    assert code == 0
    captured = capsys.readouterr()
    assert "req/s" in captured.err  # the progress line
    assert "| 4 |" in captured.out
    report = json.loads((out / "bench.json").read_text())
    assert [s["concurrency"] for s in report["steps"]] == [1, 4]
    for step in report["steps"]:
        assert step["ok"] > 0 and step["errors"] == {}
        assert step["throughput_rps"] > 0 and step["latency_ms"]["p99"] >= step["latency_ms"]["p50"]
        assert step["server_median_ms"]["model"] > 0
        assert step["poses_per_response"] == 1
        assert step["batch_from_metrics"]["det"]["calls"] > 0
    assert report["best"]["throughput_rps"] == max(s["throughput_rps"] for s in report["steps"])
    assert report["command"].startswith("sextant bench --url")
    png = cv2.imdecode(np.frombuffer((out / "bench.png").read_bytes(), np.uint8), cv2.IMREAD_COLOR)
    assert png is not None
