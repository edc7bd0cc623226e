"""An inputs folder in the examples/ layout, made from the fixture scene."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.api.test_live import free_port, wait_ready
from tests.support.stores import Scenario


@pytest.fixture
def inputs_dir(tmp_path: Path, scenario: Scenario) -> Path:
    folder = tmp_path / "inputs"
    folder.mkdir()
    (folder / "scene.png").write_bytes(scenario.rgb_png)
    (folder / "scene_depth.png").write_bytes(scenario.depth_png)
    (folder / "other.png").write_bytes(scenario.rgb_png)
    (folder / "camera.json").write_text(json.dumps(scenario.camera))
    return folder


@pytest.fixture
def live_url(scenario: Scenario, tmp_path: Path) -> Iterator[str]:
    """A real server on a free port; its log goes to a file (a full pipe would stall it)."""
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    with open(tmp_path / "server.log", "wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "serve", "--host", "127.0.0.1",
             "--port", str(port), "--store", str(scenario.store)],
            env={**os.environ, "SEXTANT_ONNX__INTRA_OP_THREADS": "1",
                 "SEXTANT_LOG_LEVEL": "warning"},
            stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip
        try:
            wait_ready(url, proc)
            yield url
        finally:
            proc.terminate()
            proc.wait(20)
