"""API keys (settings or a file, Bearer or X-API-Key), open probes, /metrics, CORS."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import httpx
import pytest

from service.testing.stores import Scenario
from tests.api.test_errors import assert_problem, form

KEY = "sk-test-0123456789abcdef"
OTHER = "sk-other-fedcba9876543210"


def _keys_file(tmp_path: Path) -> Path:
    path = tmp_path / "keys.txt"
    path.write_text(f"# one key a line\n\n{KEY}\n  {OTHER}  \n", encoding="utf-8")
    return path


@pytest.fixture(params=["settings", "file"])
def auth(request: pytest.FixtureRequest, tmp_path: Path) -> dict[str, Any]:
    if request.param == "settings":
        return {"api_keys": [KEY, OTHER]}
    return {"api_keys_file": str(_keys_file(tmp_path))}


@pytest.mark.parametrize(
    "headers",
    [
        {"Authorization": f"Bearer {KEY}"},
        {"Authorization": f"bearer {OTHER}"},
        {"X-API-Key": KEY},
    ],
)
async def test_a_valid_key_is_accepted(
    client_for: Any, auth: dict[str, Any], headers: dict[str, str]
) -> None:
    async with client_for(auth=auth) as c:
        r = await c.get("/v1/models", headers=headers)
        assert r.status_code == 200, r.text


@pytest.mark.parametrize(
    "headers",
    [
        {},
        {"Authorization": "Bearer wrong"},
        {"Authorization": f"Basic {KEY}"},
        {"Authorization": "Bearer "},
        {"X-API-Key": KEY[:-1]},
        {"X-API-Key": "wrong", "Authorization": f"Bearer {KEY}"},  # X-API-Key wins when both given
    ],
)
async def test_a_missing_or_wrong_key_is_401(
    client_for: Any, auth: dict[str, Any], headers: dict[str, str], scenario: Scenario
) -> None:
    async with client_for(auth=auth) as c:
        for r in (
            await c.get("/v1/models", headers=headers),
            await c.post("/v1/pose", headers=headers, **form(scenario)),
        ):
            body = assert_problem(r, 401)
            assert body["type"] == "/problems/unauthorized"
            assert r.headers["www-authenticate"].startswith("Bearer")
            assert KEY not in r.text


async def test_probes_are_open_and_metrics_is_open_by_default(client_for: Any) -> None:
    async with client_for(auth={"api_keys": [KEY]}) as c:
        assert (await c.get("/healthz")).status_code == 200
        assert (await c.get("/readyz")).status_code == 200
        assert (await c.get("/metrics")).status_code == 200


async def test_protect_metrics_needs_a_key_for_metrics_only(client_for: Any) -> None:
    async with client_for(auth={"api_keys": [KEY], "protect_metrics": True}) as c:
        assert_problem(await c.get("/metrics"), 401)
        r = await c.get("/metrics", headers={"X-API-Key": KEY})
        assert r.status_code == 200 and "sextant_requests_total" in r.text
        assert (await c.get("/healthz")).status_code == 200
        assert (await c.get("/readyz")).status_code == 200


async def test_no_keys_means_no_auth(client: httpx.AsyncClient) -> None:
    assert (await client.get("/v1/models")).status_code == 200


async def test_keys_never_appear_in_logs(
    client_for: Any, scenario: Scenario, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.DEBUG)
    async with client_for(auth={"api_keys": [KEY]}) as c:
        await c.post("/v1/pose", headers={"Authorization": f"Bearer {KEY}"}, **form(scenario))
        await c.post("/v1/pose", headers={"X-API-Key": KEY}, **form(scenario, rgb=b"not an image"))
        await c.get("/v1/models", headers={"X-API-Key": KEY + "x"})
        await c.get("/v1/models", headers={"Authorization": f"Bearer {OTHER}"})
    assert caplog.records, "the access log should have logged the requests"
    for record in caplog.records:
        text = record.getMessage() + json.dumps(record.__dict__, default=str)
        assert KEY not in text and OTHER not in text, record


async def test_cors_is_off_by_default(client: httpx.AsyncClient) -> None:
    r = await client.get("/healthz", headers={"Origin": "https://app.example"})
    assert "access-control-allow-origin" not in r.headers
    pre = await client.options(
        "/v1/pose",
        headers={"Origin": "https://app.example", "Access-Control-Request-Method": "POST"},
    )
    assert "access-control-allow-origin" not in pre.headers


async def test_cors_when_origins_are_set(client_for: Any, scenario: Scenario) -> None:
    origin = "https://app.example"
    async with client_for(cors_origins=[origin], auth={"api_keys": [KEY]}) as c:
        # a preflight carries no credentials: it must pass before the key check
        pre = await c.options(
            "/v1/pose",
            headers={
                "Origin": origin,
                "Access-Control-Request-Method": "POST",
                "Access-Control-Request-Headers": "authorization, content-type, x-request-id",
            },
        )
        assert pre.status_code == 200, pre.text
        assert pre.headers["access-control-allow-origin"] == origin
        assert "POST" in pre.headers["access-control-allow-methods"]
        allowed = pre.headers["access-control-allow-headers"].lower()
        assert "authorization" in allowed and "x-api-key" in allowed
        r = await c.get("/v1/models", headers={"Origin": origin, "X-API-Key": KEY})
        assert r.status_code == 200
        assert r.headers["access-control-allow-origin"] == origin
        # another origin gets no CORS grant
        other = await c.get("/healthz", headers={"Origin": "https://evil.example"})
        assert "access-control-allow-origin" not in other.headers
        bad = await c.options(
            "/v1/pose",
            headers={"Origin": "https://evil.example", "Access-Control-Request-Method": "POST"},
        )
        assert bad.status_code == 400
