"""JSON log lines carry the request id; no image bytes and no API keys are ever logged."""

from __future__ import annotations

import base64
import io
import json
import logging
import sys
from collections.abc import Iterator
from typing import Any

import pytest

from service.logs import JsonFormatter, configure_logging, request_id_var
from service.testing.stores import Scenario
from tests.api.test_errors import form

KEY = "sk-log-test-5f1e2d3c4b5a"


@pytest.fixture
def root_lines() -> Iterator[io.StringIO]:
    """Everything the root logger emits during the test, formatted as the service formats it."""
    stream = io.StringIO()
    handler = logging.StreamHandler(stream)
    handler.setFormatter(JsonFormatter())
    root = logging.getLogger()
    old_level = root.level
    root.addHandler(handler)
    root.setLevel(logging.DEBUG)
    try:
        yield stream
    finally:
        root.removeHandler(handler)
        root.setLevel(old_level)


def _entries(stream: io.StringIO) -> list[dict[str, Any]]:
    return [json.loads(line) for line in stream.getvalue().splitlines() if line.strip()]


def test_formatter_writes_one_json_object_with_the_request_id() -> None:
    record = logging.LogRecord("sextant.x", logging.WARNING, __file__, 1, "a %s", ("b",), None)
    record.status = 418
    token = request_id_var.set("rid-1")
    try:
        entry = json.loads(JsonFormatter().format(record))
    finally:
        request_id_var.reset(token)
    assert entry["msg"] == "a b" and entry["level"] == "warning" and entry["logger"] == "sextant.x"
    assert entry["request_id"] == "rid-1" and entry["status"] == 418
    assert entry["ts"].endswith("Z")
    assert "request_id" not in json.loads(JsonFormatter().format(record))


def test_formatter_keeps_the_traceback_on_one_line() -> None:
    try:
        raise ValueError("boom")
    except ValueError:
        record = logging.LogRecord("x", logging.ERROR, __file__, 1, "failed", (), sys.exc_info())
    line = JsonFormatter().format(record)
    assert "\n" not in line and "ValueError: boom" in json.loads(line)["exc"]


def test_configure_logging_installs_one_json_handler() -> None:
    root = logging.getLogger()
    saved, level = root.handlers[:], root.level
    try:
        configure_logging("warning")
        assert len(root.handlers) == 1
        assert isinstance(root.handlers[0].formatter, JsonFormatter)
        assert root.level == logging.WARNING
        assert logging.getLogger("uvicorn.error").propagate
    finally:
        root.handlers[:] = saved
        root.setLevel(level)


async def test_request_logs_are_json_with_the_given_request_id(
    client_for: Any, scenario: Scenario, root_lines: io.StringIO
) -> None:
    async with client_for() as c:
        r = await c.post("/v1/pose", headers={"X-Request-ID": "req-42"}, **form(scenario))
        assert r.status_code == 200
        await c.get("/v1/models/nope", headers={"X-Request-ID": "req-43"})
    entries = _entries(root_lines)  # every line must parse
    access = [e for e in entries if e["logger"] == "sextant.access"]
    by_id = {e.get("request_id"): e for e in access}
    assert by_id["req-42"]["route"] == "/v1/pose" and by_id["req-42"]["status"] == 200
    assert by_id["req-42"]["method"] == "POST" and by_id["req-42"]["duration_ms"] > 0
    assert by_id["req-43"]["status"] == 404


async def test_no_image_bytes_and_no_keys_in_any_log_record(
    client_for: Any, scenario: Scenario, root_lines: io.StringIO
) -> None:
    b64 = base64.b64encode(scenario.rgb_png).decode()
    async with client_for(auth={"api_keys": [KEY]}) as c:
        auth = {"Authorization": f"Bearer {KEY}"}
        await c.post("/v1/pose", headers=auth, **form(scenario))
        await c.post("/v1/pose", headers=auth, **form(scenario, rgb=scenario.rgb_png[:300]))
        await c.post("/v1/pose", headers=auth, json={"rgb_base64": b64, "camera": scenario.camera})
        await c.post(
            "/v1/pose",
            headers=auth,
            json={"rgb_base64": b64[:-7] + "!!", "camera": scenario.camera},
        )
        await c.post("/v1/pose", headers={"X-API-Key": KEY + "-wrong"}, **form(scenario))
    text = root_lines.getvalue()
    assert text.count("\n") >= 5
    assert KEY not in text
    # no run of image bytes, raw (as a decoder would print them) or base64
    assert b64[100:160] not in text and b64[-60:] not in text
    raw = scenario.rgb_png[64:96]
    assert raw.decode("latin-1") not in text and repr(raw)[2:-1] not in text
    assert max(len(line) for line in text.splitlines()) < 4000
