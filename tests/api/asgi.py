"""A hand-made ASGI call of ``POST /v1/pose``, for tests that play a client an HTTP client cannot
(one that leaves mid-body, or stays while the server shuts down)."""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Any

Message = dict[str, Any]


async def sent_by(
    app: Any, scope: dict[str, Any], receive: Callable[[], Awaitable[Message]]
) -> list[Message]:
    """Run one ASGI call of ``app`` on ``scope``; the messages it sent."""
    sent: list[Message] = []

    async def send(message: Message) -> None:
        sent.append(message)

    await app(scope, receive, send)
    return sent


def pose_scope(headers: list[tuple[bytes, bytes]]) -> dict[str, Any]:
    """The HTTP scope of ``POST /v1/pose`` from a loopback client sending ``headers``."""
    return {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "POST",
        "scheme": "http",
        "path": "/v1/pose",
        "raw_path": b"/v1/pose",
        "query_string": b"",
        "root_path": "",
        "headers": headers,
        "client": ("127.0.0.1", 50000),
        "server": ("sextant.test", 80),
        "state": {},
    }
