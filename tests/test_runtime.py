"""Settings that cannot work together are refused at start-up, each conflict named: by the
runtime (``SettingsError``) and by ``sextant serve`` (exit 2, the message on stderr)."""

from __future__ import annotations

from typing import Any

import pytest

from service.cli import main
from service.errors import SettingsError
from service.runtime import Runtime
from service.testing.stores import Scenario
from tests.conftest import make_settings


@pytest.mark.parametrize(
    ("overrides", "says"),
    [
        # a request may send max_detections crops: a shorter queue answers "retry" forever
        (
            {"batching": {"queue_size": 8}, "limits": {"max_detections": 50}},
            "the queue of pose model 'pose-keypoints2d' holds 8 crops, fewer than "
            "limits.max_detections (50)",
        ),
        (
            {"batching": {"per_model": {"pose-nocs": {"queue_size": 3}}}},
            "pipeline 'test-nocs'",
        ),
        (
            {"limits": {"default_timeout_ms": 70_000, "max_timeout_ms": 60_000}},
            "limits.default_timeout_ms (70000) is over limits.max_timeout_ms (60000)",
        ),
        (
            {"http": {"body_timeout_s": 90}, "limits": {"max_timeout_ms": 60_000}},
            "http.body_timeout_s (90) is longer than limits.max_timeout_ms",
        ),
        (
            {"fetch": {"connect_timeout_s": 30, "total_timeout_s": 20}},
            "fetch.connect_timeout_s (30) is longer than fetch.total_timeout_s (20)",
        ),
        (
            {"limits": {"max_pixels": 4096 * 4096, "max_decoded_bytes": 64 * 1024 * 1024}},
            "limits.max_decoded_bytes (67108864) is below what one frame",
        ),
        ({"fetch": {"allow_ports": [0, 443]}}, "fetch.allow_ports holds [0]"),
    ],
)
def test_conflicting_limits_refuse_to_start(
    scenario: Scenario, overrides: dict[str, Any], says: str
) -> None:
    settings = make_settings(scenario.store, **{"batching": {"warmup": False}, **overrides})
    with pytest.raises(SettingsError, match="settings that cannot work together") as info:
        Runtime(settings)
    assert says in info.value.detail


def test_the_defaults_work_together(scenario: Scenario) -> None:
    assert make_settings(scenario.store).conflicts() == []
    Runtime(make_settings(scenario.store, batching={"warmup": False}))


def test_sextant_serve_exits_2_naming_the_conflict(
    scenario: Scenario, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import service.logs

    monkeypatch.setattr(service.logs, "configure_logging", lambda level: None)  # keep pytest's
    monkeypatch.setenv("SEXTANT_BATCHING__QUEUE_SIZE", "4")
    monkeypatch.setenv("SEXTANT_ONNX__INTRA_OP_THREADS", "1")
    assert main(["serve", "--store", str(scenario.store), "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert "cannot start: settings that cannot work together" in err
    assert "raise batching.queue_size or lower limits.max_detections" in err
