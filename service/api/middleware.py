"""Pure ASGI middleware: request ids, metrics, the last-resort answer, the body's size cap and
read timeout (enforced while reading), API keys."""

from __future__ import annotations

import asyncio
import hmac
import logging
import re
import time
import uuid
from collections.abc import Awaitable, Callable, MutableMapping
from typing import Any

from service.api.kserve import v2_error
from service.api.problems import problem_for
from service.errors import PayloadTooLarge, RequestTimeout, ShuttingDown, Unauthorized
from service.logs import request_id_var

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

access_log = logging.getLogger("sextant.access")

_REQUEST_ID = re.compile(r"^[A-Za-z0-9._:\-]{1,128}$")
OPEN_PATHS = frozenset({"/healthz", "/readyz", "/", "/demo"})  # "/demo": its calls need a key


def _error(scope: Scope, exc: Exception) -> Any:
    """The response for an error answered here: the v2 protocol's ``{"error": ...}`` on its
    routes (KServe clients parse that), a problem document everywhere else."""
    if str(scope.get("path", "")).startswith("/v2"):
        return v2_error(exc)
    return problem_for(exc)


def _header(scope: Scope, name: bytes) -> str | None:
    for k, v in scope.get("headers", []):
        if k.lower() == name:
            return str(v.decode("latin-1"))
    return None


class _HttpMiddleware:
    """Hands anything but an HTTP request (lifespan events) straight to ``app``; an HTTP request
    to ``handle``."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        await self.handle(scope, receive, send)

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        raise NotImplementedError


class MetricsMiddleware(_HttpMiddleware):
    """Counts requests by route template and status, times them, stamps ``state.started``."""

    def __init__(self, app: ASGIApp, metrics: Any) -> None:
        super().__init__(app)
        self.metrics = metrics

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        started = time.monotonic()
        scope.setdefault("state", {})["started"] = started
        status = 500

        async def send_observed(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = int(message["status"])
            await send(message)

        self.metrics.in_flight.inc()
        try:
            await self.app(scope, receive, send_observed)
        finally:
            self.metrics.in_flight.dec()
            route = getattr(scope.get("route"), "path", None) or "unmatched"
            seconds = time.monotonic() - started
            self.metrics.requests.labels(route, str(status)).inc()
            self.metrics.request_latency.labels(route).observe(seconds)
            access_log.info(
                "%s %s %d",
                scope.get("method"),
                route,
                status,
                extra={
                    "method": scope.get("method"),
                    "route": route,
                    "status": status,
                    "duration_ms": round(seconds * 1000.0, 3),
                },
            )


class RequestIdMiddleware(_HttpMiddleware):
    """Takes a sane ``X-Request-ID`` from the client or makes one; echoes it on the response."""

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        given = _header(scope, b"x-request-id")
        rid = given if given and _REQUEST_ID.match(given) else uuid.uuid4().hex
        scope.setdefault("state", {})["request_id"] = rid
        token = request_id_var.set(rid)

        started = False

        async def send_with_id(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
                message.setdefault("headers", []).append((b"x-request-id", rid.encode()))
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        finally:
            request_id_var.reset(token)


class LastResortMiddleware(_HttpMiddleware):
    """Answers, as a problem document, what nothing inside answered: an unhandled exception
    (500) and a request still running when the shutdown grace ends (uvicorn cancels it; 503
    with ``Retry-After`` instead of uvicorn's plain-text 500).

    It sits inside the request-id and metrics middleware, so that these answers carry the
    request id and are counted with their status like every other response.
    """

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        started = False

        async def send_observed(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, receive, send_observed)
        except asyncio.CancelledError:
            if not started:
                stopping = ShuttingDown("the server stopped before the request finished")
                await _error(scope, stopping)(scope, receive, send)
            raise  # still cancelled: the answer is written, the task ends as it was told
        except Exception as exc:
            if started:
                raise
            await _error(scope, exc)(scope, receive, send)


class BodyLimitMiddleware(_HttpMiddleware):
    """413 from the Content-Length header, or as soon as the streamed body passes the cap;
    408 when the body has not arrived ``timeout_s`` after the headers."""

    def __init__(self, app: ASGIApp, max_bytes: int, timeout_s: float | None = None) -> None:
        super().__init__(app)
        self.max_bytes = max_bytes
        self.timeout_s = timeout_s

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        length = _header(scope, b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            await self._reject(scope, receive, send)
            return
        seen = 0
        complete = False
        loop = asyncio.get_running_loop()
        read_by = None if self.timeout_s is None else loop.time() + self.timeout_s

        async def counted() -> Message:
            nonlocal seen, complete
            if complete or read_by is None:  # after the body: the wait for a disconnect
                message = await receive()
            else:
                try:
                    async with asyncio.timeout_at(read_by):
                        message = await receive()
                except TimeoutError:
                    raise RequestTimeout(
                        f"the request body did not arrive within {self.timeout_s:g} s "
                        "of its headers",
                        field="body",
                    ) from None
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                complete = not message.get("more_body", False)
                if seen > self.max_bytes:
                    raise self._too_large()
            return message

        await self.app(scope, counted, send)

    def _too_large(self) -> PayloadTooLarge:
        return PayloadTooLarge(
            f"the request body is over the {self.max_bytes}-byte limit", field="body"
        )

    async def _reject(self, scope: Scope, receive: Receive, send: Send) -> None:
        response = _error(scope, self._too_large())
        response.headers["connection"] = "close"
        await response(scope, receive, send)


class ApiKeyMiddleware(_HttpMiddleware):
    """``Authorization: Bearer KEY`` or ``X-API-Key: KEY``, compared in constant time."""

    def __init__(self, app: ASGIApp, keys: list[str], *, protect_metrics: bool) -> None:
        super().__init__(app)
        self.keys = [k.encode() for k in keys]
        self.open = set(OPEN_PATHS) | (set() if protect_metrics else {"/metrics"})

    def _authorised(self, scope: Scope) -> bool:
        given = _header(scope, b"x-api-key")
        auth = _header(scope, b"authorization")
        if given is None and auth is not None and auth[:7].lower() == "bearer ":
            given = auth[7:].strip()
        if not given:
            return False
        g = given.encode()
        ok = False
        for k in self.keys:  # no early exit: the time does not depend on which key matched
            ok |= hmac.compare_digest(g, k)
        return ok

    async def handle(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["path"] in self.open or self._authorised(scope):
            await self.app(scope, receive, send)
            return
        response = _error(scope, Unauthorized("a valid API key is required (Bearer or X-API-Key)"))
        await response(scope, receive, send)
