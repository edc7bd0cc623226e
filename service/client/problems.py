"""Non-2xx answers as ``SextantHTTPError``, carrying the RFC 9457 problem document."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import httpx


class SextantHTTPError(Exception):
    """A non-2xx answer. ``problem`` is the RFC 9457 body (or a stand-in built from the status)."""

    def __init__(self, status: int, problem: Mapping[str, Any], retry_after_s: float | None):
        self.status = status
        self.problem = dict(problem)
        self.title = str(problem.get("title", ""))
        self.detail = str(problem.get("detail", ""))
        self.field: str | None = problem.get("field")
        self.type: str | None = problem.get("type")
        self.request_id: str | None = problem.get("request_id")
        self.retry_after_s = retry_after_s
        where = f" [{self.field}]" if self.field else ""
        super().__init__(f"{status} {self.title}: {self.detail}{where}")


def _retry_after(response: httpx.Response) -> float | None:
    value = response.headers.get("retry-after")
    if value is None:
        return None
    try:
        return float(value)
    except ValueError:
        return None  # an HTTP date; the service sends seconds


def raise_for_problem(response: httpx.Response) -> None:
    """Raise ``SextantHTTPError`` for a 4xx/5xx response; do nothing otherwise."""
    if response.status_code < 400:
        return
    try:
        body = response.json()
        if not isinstance(body, dict):
            raise ValueError
    except ValueError:
        body = {"title": response.reason_phrase, "detail": response.text[:500]}
    body.setdefault("status", response.status_code)
    raise SextantHTTPError(response.status_code, body, _retry_after(response))


def is_ready(response: httpx.Response) -> bool:
    """A ``/readyz`` answer: True when ready, False while warming up (503), else raises."""
    if response.status_code == 503:
        return False
    raise_for_problem(response)
    return True
