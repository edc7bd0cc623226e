"""A store whose detector has the end-to-end output form serves the same poses."""

from __future__ import annotations

from pathlib import Path

from service.testing.stores import Scenario
from tests.conftest import store_with_detector, the_scene_pose


async def test_end2end_detector(scenario: Scenario, tmp_path: Path) -> None:
    await the_scene_pose(store_with_detector(scenario, tmp_path, "end2end"), scenario)
