"""Connection guards for uvicorn: slow and idle clients are cut off, open connections bounded.

uvicorn (0.57, httptools) arms a keep-alive timer only after a response, and any byte from the
client cancels it; a connection that never completes its headers, or sends its body a byte at
a time, is never closed. A few hundred such sockets hold the service for everyone, ``/healthz``
included, before any middleware (auth among them) runs. This protocol adds, per connection:

- a **header timeout** (``http.header_timeout_s``): from the connection (or from the end of the
  keep-alive wait) to the end of the request's headers; then the connection is closed;
- a **header size cap** (``http.max_header_bytes``): more bytes without the end of the headers
  is a 431 and a closed connection;
- a **body backstop**: the body timeout itself (``http.body_timeout_s``) is a 408 from
  ``BodyLimitMiddleware`` while the app reads the body; a body nobody reads (the app answered
  early) is cut off here, ``BODY_GRACE_S`` later;
- a **keep-alive timeout** (``http.keep_alive_timeout_s``) that trickled bytes cannot extend;
- a **connection cap** (``http.max_connections``): a connection past it closes the connection
  that has waited longest for its headers (a slow client, most likely), or, when every
  connection is serving a request, is answered 503 itself. Either way ``/healthz`` on a new
  connection gets through a flood of idle sockets.

Closures are counted in ``sextant_connections_closed_total{reason}`` and logged at debug level
(under attack they are many).
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from typing import Any, ClassVar, cast

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

from service.settings import HttpSettings

log = logging.getLogger("sextant.connections")

BODY_GRACE_S = 1.0


def _raw_problem(status: int, phrase: str, title: str, detail: str) -> bytes:
    body = json.dumps(
        {"type": f"/problems/http-{status}", "title": title, "status": status, "detail": detail}
    ).encode()
    head = (
        f"HTTP/1.1 {status} {phrase}\r\ncontent-type: application/problem+json\r\n"
        f"content-length: {len(body)}\r\nretry-after: 1\r\nconnection: close\r\n\r\n"
    )
    return head.encode("ascii") + body


class GuardedHttpToolsProtocol(HttpToolsProtocol):
    """uvicorn's httptools protocol with the guards above; build with :func:`guarded_protocol`."""

    guards: ClassVar[HttpSettings] = HttpSettings()
    metrics: ClassVar[Any] = None  # ServiceMetrics, or None

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # uvicorn types it int; call_later takes the float
        self.timeout_keep_alive = self.guards.keep_alive_timeout_s  # type: ignore[assignment]
        self._timer: asyncio.TimerHandle | None = None
        self._waiting_since: float | None = None  # waiting for headers: may be evicted
        self._header_bytes = 0
        self._reading_body = False

    # -- the phases of a connection -------------------------------------------------------
    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        if self._over_capacity() and not self._make_room():
            self._count("refused")
            self.transport.write(
                _raw_problem(
                    503,
                    "Service Unavailable",
                    "Service overloaded",
                    "too many open connections; retry",
                )
            )
            self.transport.close()
            return
        self._wait_for_headers(self.guards.header_timeout_s)

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        if self._waiting_since is None or self.transport.is_closing():
            return
        self._header_bytes += len(data)
        if self._header_bytes > self.guards.max_header_bytes:
            self._count("headers_too_large")
            self._disarm()
            self._waiting_since = None
            self.transport.write(
                _raw_problem(
                    431,
                    "Request Header Fields Too Large",
                    "Request headers too large",
                    f"the request headers are over {self.guards.max_header_bytes} bytes",
                )
            )
            self.transport.close()

    def on_headers_complete(self) -> None:
        self._waiting_since = None
        self._reading_body = True
        self._arm(self.guards.body_timeout_s + BODY_GRACE_S, "body_timeout")
        super().on_headers_complete()

    def on_message_complete(self) -> None:
        super().on_message_complete()
        self._reading_body = False
        self._disarm()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        # idle again (no pipelined request started, the body all read): the keep-alive wait,
        # then the next request's headers, within a bound that trickled bytes do not move
        if (
            not self.transport.is_closing()
            and not self._reading_body
            and self.timeout_keep_alive_task is not None
        ):
            self._wait_for_headers(self.guards.keep_alive_timeout_s + self.guards.header_timeout_s)

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        self._waiting_since = None
        super().connection_lost(exc)

    # -- timers ---------------------------------------------------------------------------
    def _wait_for_headers(self, seconds: float) -> None:
        self._waiting_since = time.monotonic()
        self._header_bytes = 0
        self._arm(seconds, "header_timeout")

    def _arm(self, seconds: float, reason: str) -> None:
        self._disarm()
        self._timer = self.loop.call_later(seconds, self._expire, reason)

    def _disarm(self) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._timer = None

    def _expire(self, reason: str) -> None:
        self._timer = None
        self._close(reason)

    def _close(self, reason: str) -> None:
        self._waiting_since = None
        if self.transport.is_closing():
            return
        self._count(reason)
        log.debug("closing a connection from %s: %s", self.client, reason)
        self.transport.close()

    def _over_capacity(self) -> bool:
        if len(self.connections) <= self.guards.max_connections:
            return False
        closing = sum(1 for c in self.connections if c.transport.is_closing())  # leaving soon
        return len(self.connections) - closing > self.guards.max_connections

    def _make_room(self) -> bool:
        """Close the connection that has waited longest for its headers; False if none."""
        waiting = [
            c
            for c in self.connections
            if isinstance(c, GuardedHttpToolsProtocol)
            and c is not self
            and c._waiting_since is not None
            and not c.transport.is_closing()
        ]
        if not waiting:
            return False
        min(waiting, key=lambda c: cast(float, c._waiting_since))._close("evicted")
        return True

    def _count(self, reason: str) -> None:
        if self.metrics is not None:
            self.metrics.connections_closed.labels(reason).inc()


def guarded_protocol(
    settings: HttpSettings, metrics: Any | None = None
) -> type[GuardedHttpToolsProtocol]:
    """The protocol class for ``uvicorn.Config(http=...)``, bound to these settings."""
    attrs = {"guards": settings, "metrics": metrics}
    return cast(
        type[GuardedHttpToolsProtocol],
        type("GuardedHttpToolsProtocol", (GuardedHttpToolsProtocol,), attrs),
    )
