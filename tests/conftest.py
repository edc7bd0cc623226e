"""Shared fixtures: a fixture model store with one pipeline per pose kind, app clients, and the
small copy of the LM-O object data in tests/data/lmo."""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Any

import httpx
import pytest

from service.api.app import create_app
from service.settings import Settings
from service.testing.stores import Scenario, build_store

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
