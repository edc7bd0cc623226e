"""Shared fixtures: a fixture model store with one pipeline per pose kind, app clients, and the
small copy of the LM-O object data in tests/data/lmo."""

from __future__ import annotations

import json
import shutil
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from service.api.app import create_app
from service.settings import Settings
from service.testing.stores import Scenario, build_store, write_detector

LMO_TEST_DIR = Path(__file__).resolve().parent / "data" / "lmo"


@pytest.fixture(scope="session")
def lmo_dir() -> Path:
    """LM-O camera, models_info and decimated meshes, BOP layout (tests/data/lmo/README.md)."""
    return LMO_TEST_DIR


@pytest.fixture(scope="session")
def scenario(tmp_path_factory: pytest.TempPathFactory) -> Scenario:
    return build_store(tmp_path_factory.mktemp("store"))


def make_settings(store: Path, **overrides: Any) -> Settings:
    base: dict[str, Any] = {"store": store, "onnx": {"intra_op_threads": 1}}
    base.update(overrides)
    return Settings.model_validate(base)


@asynccontextmanager
async def running_client(app: Any) -> AsyncIterator[httpx.AsyncClient]:
    async with app.router.lifespan_context(app):
        await app.state.runtime.wait_ready()
        transport = httpx.ASGITransport(app=app, raise_app_exceptions=False)
        async with httpx.AsyncClient(transport=transport, base_url="http://sextant.test") as c:
            yield c


def store_with_detector(scenario: Scenario, root: Path, kind: str) -> Path:
    """A copy of the fixture store (at ``root/store``) with its detector in ``kind``'s form."""
    store = root / "store"
    shutil.copytree(scenario.store, store)
    write_detector(store / "models/det", kind)
    return store


async def the_scene_pose(store: Path, scenario: Scenario) -> dict[str, Any]:
    """The one pose an app on ``store`` answers for the scene, checked against the true pose."""
    async with running_client(create_app(make_settings(store))) as c:
        r = await c.post(
            "/v1/pose",
            files={"rgb": ("a.png", scenario.rgb_png, "image/png")},
            data={"camera": json.dumps(scenario.camera)},
        )
    assert r.status_code == 200, r.text
    (pose,) = r.json()["poses"]
    np.testing.assert_allclose(
        np.array(pose["translation_m"]) * 1000, scenario.t_cam_from_obj_mm, atol=1.0
    )
    np.testing.assert_allclose(pose["bbox_xyxy"], scenario.box_xyxy, atol=0.01)
    return pose


@pytest.fixture
def client_for(scenario: Scenario) -> Callable[..., Any]:
    """``async with client_for(**settings_overrides) as client`` -> a client of a fresh app."""

    def make(**overrides: Any) -> Any:
        app = create_app(make_settings(scenario.store, **overrides))
        return running_client(app)

    return make


@pytest.fixture
async def client(client_for: Callable[..., Any]) -> AsyncIterator[httpx.AsyncClient]:
    async with client_for() as c:
        yield c
