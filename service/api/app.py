"""``create_app``: the FastAPI application, built from settings and a runtime that are passed in."""

from __future__ import annotations

import json
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.utils import get_openapi
from starlette.exceptions import HTTPException as StarletteHTTPException

from service import __version__
from service.api import demo, kserve
from service.api.metrics import ServiceMetrics
from service.api.middleware import (
    OPEN_PATHS,
    ApiKeyMiddleware,
    BodyLimitMiddleware,
    LastResortMiddleware,
    MetricsMiddleware,
    RequestIdMiddleware,
)
from service.api.problems import (
    http_error_handler,
    sextant_error_handler,
    unhandled_error_handler,
    validation_error_handler,
)
from service.api.routes import router
from service.api.schemas import PoseRequestJSON, Problem
from service.errors import SextantError
from service.io.fetch import UrlFetcher
from service.runtime import Runtime
from service.settings import Settings
from service.store.loader import SessionFactory

log = logging.getLogger("sextant.api")


def _new_app(lifespan: Any = None) -> FastAPI:
    app = FastAPI(
        title="Sextant",
        version=__version__,
        summary="6D object pose estimation over HTTP",
        description=(
            "Send an RGB image (optionally aligned depth) and camera intrinsics; get each "
            "detected object's pose (camera-from-object rotation, translation in metres), "
            "confidence and per-stage timings. Errors are RFC 9457 problem documents."
        ),
        lifespan=lifespan,
    )
    app.include_router(router)
    app.include_router(kserve.router)  # /v2: the Open Inference Protocol
    app.include_router(demo.router)  # /demo: the browser demo page

    def custom_openapi() -> dict[str, Any]:
        if app.openapi_schema:
            return app.openapi_schema
        schema = get_openapi(
            title=app.title,
            version=app.version,
            summary=app.summary,
            description=app.description,
            routes=app.routes,
        )
        defs = PoseRequestJSON.model_json_schema(ref_template="#/components/schemas/{model}")
        components = schema.setdefault("components", {}).setdefault("schemas", {})
        for name, sub in defs.pop("$defs", {}).items():
            components.setdefault(name, sub)
        components["PoseRequestJSON"] = defs
        components["Problem"] = Problem.model_json_schema(
            ref_template="#/components/schemas/{model}"
        )
        _document_problems(schema)
        app.openapi_schema = schema
        return schema

    app.openapi = custom_openapi  # type: ignore[method-assign]
    return app


def _document_problems(schema: dict[str, Any]) -> None:
    """Every error the middleware and handlers can send, as the problem+json it is served as.

    FastAPI documents its own 422 body (``HTTPValidationError``) but the handler answers with a
    problem; and any route but the open probes may answer 401 when API keys are configured.
    """
    problem = {"application/problem+json": {"schema": {"$ref": "#/components/schemas/Problem"}}}
    for path, ops in schema.get("paths", {}).items():
        for op in ops.values():
            responses = op.setdefault("responses", {})
            if "422" in responses:
                responses["422"] = {"description": "validation failed", "content": problem}
            if path not in OPEN_PATHS:
                responses.setdefault(
                    "401",
                    {
                        "description": "missing or wrong API key (when keys are configured)",
                        "content": problem,
                    },
                )
    components = schema.get("components", {}).get("schemas", {})
    for unused in ("HTTPValidationError", "ValidationError"):
        if f'schemas/{unused}"' not in json.dumps(schema):
            components.pop(unused, None)


def openapi_spec() -> dict[str, Any]:
    """The API's OpenAPI document, without loading any model."""
    return _new_app().openapi()


def create_app(
    settings: Settings,
    *,
    runtime: Runtime | None = None,
    session_factory: SessionFactory | None = None,
    fetcher: UrlFetcher | None = None,
) -> FastAPI:
    """Load the store (raising on any error), wire the routes; models start in the lifespan."""
    metrics = ServiceMetrics()
    rt = runtime or Runtime(settings, session_factory=session_factory, observer=metrics)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await rt.start(wait=False)  # /readyz says 503 until the warm-up is over
        try:
            yield
        finally:
            await rt.stop()

    app = _new_app(lifespan)
    app.state.settings = settings
    app.state.runtime = rt
    app.state.metrics = metrics
    app.state.fetcher = fetcher or UrlFetcher.from_settings(settings.fetch)
    app.add_exception_handler(SextantError, sextant_error_handler)
    app.add_exception_handler(RequestValidationError, validation_error_handler)
    app.add_exception_handler(StarletteHTTPException, http_error_handler)
    app.add_exception_handler(Exception, unhandled_error_handler)

    keys = settings.auth.keys()
    if keys:
        app.add_middleware(
            ApiKeyMiddleware, keys=keys, protect_metrics=settings.auth.protect_metrics
        )
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST"],
            allow_headers=["Authorization", "X-API-Key", "Content-Type", "X-Request-ID"],
        )
    # the last added is the outermost: ids first, then metrics see every status (413s and
    # the last-resort 500s and 503s included)
    app.add_middleware(
        BodyLimitMiddleware,
        max_bytes=settings.limits.max_request_bytes,
        timeout_s=settings.http.body_timeout_s,
    )
    app.add_middleware(LastResortMiddleware)
    app.add_middleware(MetricsMiddleware, metrics=metrics)
    app.add_middleware(RequestIdMiddleware)

    return app
