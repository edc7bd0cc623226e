"""schemathesis against the committed ``openapi.yaml``, calling the ASGI app on the fixture store.

Bounded and deterministic: at most ``MAX_EXAMPLES`` generated cases per operation, derandomized
(the seed comes from each test's name), no example database. Every response must be a documented
status with a documented content type and a body that matches its schema, and none may be a 5xx.
"""

from __future__ import annotations

import base64
import json
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    negative_data_rejection,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from service.api.app import create_app
from service.testing.stores import Scenario
from tests.conftest import make_settings

SPEC = Path(__file__).resolve().parents[2] / "openapi.yaml"
MAX_EXAMPLES = 100
CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
    negative_data_rejection,
]


class FixtureApp:
    """An ASGI app that forwards to one built on the session's fixture store.

    The spec is loaded at import (collection needs its operations) but the store is a fixture, so
    the real app is plugged in by ``_plug_app``. (``schemathesis.pytest.from_fixture`` is the
    usual way, but under pytest 9.2 it fails: 'Function' object has no attribute '_nodeid'.)
    schemathesis runs the lifespan on its own event-loop thread, once per test.
    """

    def __init__(self) -> None:
        self.target: Any = None

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if self.target is None:
            raise RuntimeError("the fixture app was not plugged in")
        await self.target(scope, receive, send)


APP = FixtureApp()
schema = schemathesis.openapi.from_path(SPEC)
schema.app = APP


@pytest.fixture(autouse=True)
def _plug_app(scenario: Scenario) -> None:
    # a fresh app per test: schemathesis ends the lifespan after each test, and a stopped
    # runtime is not restartable (its workers' executors are shut down)
    APP.target = create_app(make_settings(scenario.store, batching={"warmup": False}))


@schema.parametrize()
@settings(
    max_examples=MAX_EXAMPLES,
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=list(HealthCheck),
)
def test_api_conforms_to_its_spec(case: Any) -> None:
    case.call_and_validate(checks=CHECKS)


pose_schema = schema.include(path=["/v1/pose", "/v1/pose/render"], method="POST")


def _with_real_images(case: Any, s: Scenario) -> bool:
    """Swap a positive case's image and camera for decodable ones; keep its fuzzed options."""
    if (
        case.meta is None
        or case.meta.generation.mode.is_negative
        or not isinstance(case.body, dict)
    ):
        return False
    # deadlines and depth inputs have their own tests; a fuzzed 1 ms deadline is a correct 504
    body = {k: v for k, v in case.body.items() if not k.startswith("depth") and k != "timeout_ms"}
    if case.media_type == "multipart/form-data":
        body.update(rgb=s.rgb_png, camera=json.dumps(s.camera))
    elif case.media_type == "application/json":
        body.pop("rgb_url", None)
        body.update(rgb_base64=base64.b64encode(s.rgb_png).decode(), camera=s.camera)
    else:
        return False
    case.body = body
    return True


@pose_schema.parametrize()
@settings(
    max_examples=MAX_EXAMPLES // 2,
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=list(HealthCheck),
)
def test_pose_options_with_a_real_image(case: Any, scenario: Scenario) -> None:
    # the schema-valid options reach the detector, the pose model and the solvers
    if _with_real_images(case, scenario):
        case.call_and_validate(checks=CHECKS[:-1])
