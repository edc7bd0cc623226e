"""The one mapping from the error hierarchy to RFC 9457 problem responses.

Statuses are looked up through each exception class's MRO, so a subclass inherits its parent's
status unless it has its own entry. Anything unmapped is a logged 500. A client that went away
is a 499 logged at info (it is the client's doing, and the answer reaches nobody); every other
status from 500 up is logged as an error. Details and fields are cut to a bounded length here
too, behind the ``echo`` of each quoting site.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from service import errors as e

log = logging.getLogger("sextant.api")

PROBLEM_MEDIA_TYPE = "application/problem+json"
MAX_DETAIL = 1000
MAX_FIELD = 128

STATUS_BY_ERROR: dict[type[Exception], tuple[int, str]] = {
    e.ImageDecodeError: (400, "unreadable-image"),
    e.CameraError: (400, "invalid-camera"),
    e.DepthError: (400, "invalid-depth"),
    e.UnsupportedMediaType: (415, "unsupported-media-type"),
    e.PayloadTooLarge: (413, "payload-too-large"),
    e.UnknownPipeline: (404, "unknown-pipeline"),
    e.UnknownModel: (404, "unknown-model"),
    e.ValidationFailed: (422, "validation"),
    e.RequestTimeout: (408, "request-timeout"),
    e.InputError: (400, "invalid-input"),
    e.ForbiddenURL: (400, "url-refused"),
    e.FetchTimeout: (504, "url-fetch-timeout"),
    e.FetchError: (400, "url-fetch-failed"),
    e.ManifestError: (500, "invalid-manifest"),
    e.StoreError: (500, "model-store"),
    e.SettingsError: (500, "settings"),
    e.InferenceError: (500, "inference-failed"),
    e.GeometryError: (422, "pose-not-solved"),
    e.ShuttingDown: (503, "shutting-down"),
    e.Overloaded: (503, "overloaded"),
    e.DeadlineExceeded: (504, "deadline-exceeded"),
    e.ClientDisconnected: (499, "client-disconnected"),
    e.Unauthorized: (401, "unauthorized"),
}
# answered with Connection: close: the rest of the body is not worth reading
_CLOSE_CONNECTION = (e.PayloadTooLarge, e.RequestTimeout, e.ShuttingDown)


def status_for(exc: BaseException) -> tuple[int, str]:
    for cls in type(exc).__mro__:
        if cls in STATUS_BY_ERROR:
            return STATUS_BY_ERROR[cls]
    return 500, "internal-error"


def problem(
    status: int,
    slug: str,
    title: str,
    detail: str,
    *,
    request: Request | None = None,
    headers: dict[str, str] | None = None,
    **extra: Any,
) -> JSONResponse:
    if len(detail) > MAX_DETAIL:
        detail = detail[:MAX_DETAIL] + f"... ({len(detail)} characters)"
    field = extra.get("field")
    if isinstance(field, str) and len(field) > MAX_FIELD:
        extra["field"] = field[:MAX_FIELD] + "..."
    body: dict[str, Any] = {
        "type": f"/problems/{slug}",
        "title": title,
        "status": status,
        "detail": detail,
    }
    if request is not None:
        path = request.url.path  # the client's own path: bounded like every echo
        body["instance"] = path if len(path) <= MAX_FIELD else path[:MAX_FIELD] + "..."
        rid = getattr(request.state, "request_id", None)
        if rid:
            body["request_id"] = rid
    body.update({k: v for k, v in extra.items() if v is not None})
    return JSONResponse(body, status_code=status, media_type=PROBLEM_MEDIA_TYPE, headers=headers)


def problem_for(exc: Exception, request: Request | None = None) -> JSONResponse:
    if isinstance(exc, e.SextantError):
        status, slug = status_for(exc)
        headers: dict[str, str] = {}
        if isinstance(exc, e.Overloaded):
            headers["Retry-After"] = str(exc.retry_after_s)
        if isinstance(exc, e.Unauthorized):
            headers["WWW-Authenticate"] = 'Bearer realm="sextant"'
        if isinstance(exc, _CLOSE_CONNECTION):
            headers["Connection"] = "close"
        if isinstance(exc, e.ClientDisconnected):
            log.info("client went away: %s", exc.detail)
        elif status >= 500:
            log.error("request failed: %s: %s", type(exc).__name__, exc.detail)
        return problem(
            status,
            slug,
            exc.title,
            exc.detail,
            request=request,
            headers=headers or None,
            field=exc.field,
        )
    log.exception("unhandled error", exc_info=exc)
    return problem(
        500,
        "internal-error",
        "Internal error",
        "an unexpected error occurred; it was logged",
        request=request,
    )


async def sextant_error_handler(request: Request, exc: Exception) -> JSONResponse:
    return problem_for(exc, request)


async def validation_error_handler(request: Request, exc: Exception) -> JSONResponse:
    errs = exc.errors() if isinstance(exc, RequestValidationError) else []
    parts = []
    for err in errs[:5]:
        loc = ".".join(str(p) for p in err.get("loc", ()) if p not in ("body", "query", "path"))
        loc = e.echo(loc) if len(loc) > 64 else loc or "request"
        parts.append(f"{loc}: {err.get('msg', 'invalid')}")
    first = errs[0].get("loc", ()) if errs else ()
    field = ".".join(str(p) for p in first if p not in ("body", "query", "path")) or None
    return problem(
        422,
        "validation",
        "Validation failed",
        "; ".join(parts) or "invalid request",
        request=request,
        field=field,
    )


async def http_error_handler(request: Request, exc: Exception) -> JSONResponse:
    status = exc.status_code if isinstance(exc, StarletteHTTPException) else 500
    detail = exc.detail if isinstance(exc, StarletteHTTPException) else "error"
    titles = {404: "Not found", 405: "Method not allowed"}
    return problem(
        status,
        "http-" + str(status),
        titles.get(status, "HTTP error"),
        str(detail),
        request=request,
        headers=getattr(exc, "headers", None),
    )


async def unhandled_error_handler(request: Request, exc: Exception) -> JSONResponse:
    return problem_for(exc, request)
