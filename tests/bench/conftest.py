"""An inputs folder in the examples/ layout, made from the fixture scene."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest

from service.testing.server import serving
from service.testing.stores import Scenario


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
def live_url(scenario: Scenario) -> Iterator[str]:
    """A real server on a free port (its log goes to a file: a full pipe would stall it)."""
    with serving(scenario.store, SEXTANT_LOG_LEVEL="warning") as url:
        yield url
