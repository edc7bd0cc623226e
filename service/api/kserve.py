"""The Open Inference Protocol (KServe v2, with Triton's extensions) beside the pose API.

The v2 models are the store's ONNX models, under their store names and versions. An infer
request goes through the same runtime as ``/v1/pose``: readiness, the request's deadline, and
the model's batching worker, where each row of the request is one item queued beside the
pipeline's images or crops (``service.batching.tensors``), under the same size, delay and queue
limits. Errors are the service's (``service.errors``) with the status of its one mapping
(``api/problems.py``), but answered in the protocol's form, ``{"error": "..."}``.

    GET  /v2                                      server metadata
    GET  /v2/health/live, /v2/health/ready        200, or 400 without a body
    GET  /v2/models/{name}[/versions/{v}]         model metadata
    GET  /v2/models/{name}[/versions/{v}]/ready   200, or 400 without a body
    GET  /v2/models/{name}[/versions/{v}]/config  Triton's model configuration (a subset)
    POST /v2/models/{name}[/versions/{v}]/infer   JSON tensors, or the binary extension
    POST /v2/repository/index                     Triton's model repository index
"""

from __future__ import annotations

import asyncio
import gzip
import logging
import zlib
from collections.abc import Callable, Coroutine
from typing import Any

import numpy as np
from fastapi import APIRouter, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from starlette.exceptions import HTTPException as StarletteHTTPException

from service import __version__
from service.api.kserve_schemas import (
    ConfigTensor,
    DynamicBatching,
    InferRequest,
    InferResponse,
    ModelConfig,
    ModelMetadata,
    RepositoryIndexRequest,
    RepositoryModel,
    ServerMetadata,
    TensorMetadata,
    V2Error,
    inline_schema,
)
from service.api.kserve_tensors import (
    DATATYPE_BY_DTYPE,
    decode_inputs,
    encode_response,
    parse_request,
    requested_outputs,
    split_body,
    timeout_ms,
)
from service.api.problems import MAX_DETAIL, status_for
from service.batching.tensors import TensorRow
from service.errors import (
    InputError,
    Overloaded,
    SextantError,
    Unauthorized,
    UnknownModel,
    echo,
)
from service.runtime import Runtime
from service.store.loader import LoadedModel

log = logging.getLogger("sextant.api")

PLATFORM = "onnxruntime_onnx"
EXTENSIONS = ["binary_tensor_data", "model_repository", "model_configuration"]
BINARY_HEADER = "Inference-Header-Content-Length"


def v2_error(exc: Exception) -> JSONResponse:
    """``{"error": detail}`` with the status the service's error mapping gives ``exc``."""
    if isinstance(exc, RequestValidationError):
        err = (exc.errors() or [{}])[0]
        where = ".".join(str(p) for p in err.get("loc", ()) if p != "body") or "body"
        exc = InputError(f"{echo(where)}: {err.get('msg', 'invalid')}")
    if isinstance(exc, SextantError):
        status, _ = status_for(exc)
        detail = exc.detail
        if status >= 500:
            log.error("v2 request failed: %s: %s", type(exc).__name__, detail)
    elif isinstance(exc, StarletteHTTPException):  # FastAPI's own: a body it cannot parse
        status, detail = exc.status_code, str(exc.detail)
    else:
        log.exception("unhandled error", exc_info=exc)
        status, detail = 500, "an unexpected error occurred; it was logged"
    if len(detail) > MAX_DETAIL:
        detail = detail[:MAX_DETAIL] + f"... ({len(detail)} characters)"
    headers: dict[str, str] = {}
    if isinstance(exc, Overloaded):
        headers["Retry-After"] = str(exc.retry_after_s)
    if isinstance(exc, Unauthorized):
        headers["WWW-Authenticate"] = 'Bearer realm="sextant"'
    return JSONResponse({"error": detail}, status_code=status, headers=headers or None)


class V2Route(APIRoute):
    """A route whose errors are answered in the protocol's form, not as problem documents."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def answer_v2(request: Request) -> Response:
            try:
                return await handler(request)
            except Exception as exc:
                return v2_error(exc)

        return answer_v2


router = APIRouter(prefix="/v2", route_class=V2Route, tags=["kserve-v2"])


def _error_docs(described: dict[int, str]) -> dict[int | str, dict[str, Any]]:
    return {status: {"model": V2Error, "description": d} for status, d in described.items()}


_NOT_READY: dict[int | str, dict[str, Any]] = {400: {"description": "not ready (no body)"}}
_MODEL_ERRORS = _error_docs({404: "no model or version of that name"})
_INFER_ERRORS = _error_docs(
    {
        400: "a tensor that does not fit the model, a body that is not an inference request",
        404: "no model or version of that name",
        500: "the model failed",
        503: "a queue is full or the models are still warming up (see Retry-After)",
        504: "deadline exceeded",
    }
)
_INFER_ERRORS[503]["headers"] = {
    "Retry-After": {"description": "seconds", "schema": {"type": "string"}}
}
_INFER_ERRORS[200] = {
    "description": "the outputs: JSON, or with binary outputs the JSON header then their bytes",
    "content": {"application/octet-stream": {}},
}


def _runtime(request: Request) -> Runtime:
    return request.app.state.runtime


def _model(rt: Runtime, name: str, version: str | None) -> LoadedModel:
    model = rt.store.models.get(name)
    if model is None:
        raise UnknownModel(
            f"no model {echo(name)}; available: {', '.join(sorted(rt.store.models))}",
            field="name",
        )
    if version is not None and version != str(model.version):
        raise UnknownModel(
            f"model {name!r} has no version {echo(version)} (it serves version {model.version})",
            field="version",
        )
    return model


def _tensors(specs: list[Any]) -> list[TensorMetadata]:
    return [
        TensorMetadata(name=t.name, datatype=DATATYPE_BY_DTYPE[t.dtype], shape=list(t.shape))
        for t in specs
    ]


def _status_only(ok: bool) -> Response:
    return Response(status_code=200 if ok else 400)


def _versioned(
    path: str, *, method: str = "GET", responses: dict[int | str, Any] | None = None, **kw: Any
) -> Callable[[Any], Any]:
    """Register ``handler(request, name, version)`` at ``/models/{name}/versions/{version}
    {path}`` and, with ``version=None``, at ``/models/{name}{path}`` (the protocol's two
    spellings), with the same documentation; ``responses`` gain the 404 of a model or version
    that is not there, which every one of them can answer."""
    kw["responses"] = {**(responses or {}), **_MODEL_ERRORS}

    def register(handler: Any) -> Any:
        async def latest(request: Request, name: str) -> Any:
            return await handler(request, name, None)

        latest.__name__ = handler.__name__ + "_latest"
        router.add_api_route("/models/{name}" + path, latest, methods=[method], **kw)
        router.add_api_route(
            "/models/{name}/versions/{version}" + path, handler, methods=[method], **kw
        )
        return handler

    return register


@router.get("", response_model=ServerMetadata, summary="Server metadata")
async def server_metadata() -> ServerMetadata:
    return ServerMetadata(name="sextant", version=__version__, extensions=EXTENSIONS)


@router.get(
    "/health/live",
    summary="Liveness (200)",
    response_class=Response,
    responses={200: {"description": "live (no body)"}},
)
async def live() -> Response:
    return _status_only(True)


@router.get(
    "/health/ready",
    summary="Readiness: every model loaded and warmed up",
    response_class=Response,
    responses={200: {"description": "ready (no body)"}, **_NOT_READY},
)
async def ready(request: Request) -> Response:
    return _status_only(_runtime(request).ready)


@_versioned(
    "",
    response_model=ModelMetadata,
    summary="Model metadata: versions, platform, input and output tensors",
)
async def model_metadata(request: Request, name: str, version: str | None) -> ModelMetadata:
    model = _model(_runtime(request), name, version)
    return ModelMetadata(
        name=name,
        versions=[str(model.version)],
        platform=PLATFORM,
        inputs=_tensors(model.manifest.inputs),
        outputs=_tensors(model.manifest.outputs),
    )


@_versioned(
    "/ready",
    response_class=Response,
    responses={200: {"description": "ready (no body)"}, **_NOT_READY},
    summary="Model readiness",
)
async def model_ready(request: Request, name: str, version: str | None) -> Response:
    rt = _runtime(request)
    _model(rt, name, version)
    return _status_only(rt.ready and rt.workers[name].alive)


@_versioned(
    "/config",
    response_model=ModelConfig,
    summary="Model configuration (Triton's extension): batching and tensors",
)
async def model_config(request: Request, name: str, version: str | None) -> ModelConfig:
    rt = _runtime(request)
    model = _model(rt, name, version)
    cfg = rt.batch_configs[name]

    def dims(specs: list[Any]) -> list[ConfigTensor]:
        return [
            ConfigTensor(
                name=t.name, data_type="TYPE_" + DATATYPE_BY_DTYPE[t.dtype], dims=list(t.shape[1:])
            )
            for t in specs
        ]

    return ModelConfig(
        name=name,
        platform=PLATFORM,
        backend="onnxruntime",
        max_batch_size=cfg.max_batch_size,
        input=dims(model.manifest.inputs),
        output=dims(model.manifest.outputs),
        dynamic_batching=DynamicBatching(
            max_queue_delay_microseconds=round(cfg.max_delay_ms * 1000.0),
            max_queue_size=cfg.queue_size,
        ),
    )


_INFER_BODY = {
    "requestBody": {
        "required": True,
        "description": (
            "An inference request. With the binary tensor extension, the body is the JSON "
            f"header (its length in the {BINARY_HEADER} header) followed by the raw tensors."
        ),
        "content": {"application/json": {"schema": inline_schema(InferRequest)}},
    }
}


async def _read_body(request: Request) -> bytes:
    body = await request.body()
    encoding = request.headers.get("content-encoding", "identity").lower()
    limit = request.app.state.settings.limits.max_request_bytes
    try:
        if encoding == "gzip":
            body = gzip.decompress(body)
        elif encoding == "deflate":
            body = zlib.decompress(body)
        elif encoding != "identity":
            raise InputError(f"Content-Encoding {encoding!r} is not supported", field="body")
    except (OSError, EOFError, zlib.error) as exc:
        raise InputError(f"the {encoding} body cannot be decompressed ({exc})") from None
    if len(body) > limit:
        raise InputError(f"the decompressed body is over the {limit}-byte limit", field="body")
    return body


@_versioned(
    "/infer",
    method="POST",
    response_model=InferResponse,
    responses=_INFER_ERRORS,
    openapi_extra=_INFER_BODY,
    summary="Run the model on input tensors (batched with the pose pipelines' calls)",
)
async def infer(request: Request, name: str, version: str | None) -> Response:
    rt = _runtime(request)
    model = _model(rt, name, version)
    if not rt.ready:
        raise Overloaded("the models are still warming up", retry_after_s=2)
    body = await _read_body(request)
    manifest = model.manifest
    limits = rt.settings.limits

    def decode() -> tuple[InferRequest, dict[str, np.ndarray], Any]:
        header, binary = split_body(body, request.headers.get(BINARY_HEADER))
        req = parse_request(header)
        arrays = decode_inputs(req, binary, manifest.inputs, name)
        return req, arrays, requested_outputs(req, manifest.outputs, name)

    req, arrays, outputs = await asyncio.to_thread(decode)
    n = next(iter(arrays.values())).shape[0]
    max_batch = rt.batch_configs[name].max_batch_size
    if n > max_batch:
        raise InputError(f"batch of {n} rows; model {name!r} takes at most {max_batch}")
    wait_ms = timeout_ms(req, limits.default_timeout_ms, limits.max_timeout_ms)
    deadline = request.state.started + wait_ms / 1000.0
    rows = [TensorRow({k: a[i] for k, a in arrays.items()}) for i in range(n)]
    results = await rt.workers[name].submit_many(rows, deadline=deadline)
    stacked = {o.name: np.stack([r[o.name] for r, _ in results]) for o in outputs}
    head: dict[str, Any] = {"model_name": name, "model_version": str(model.version)}
    if req.id is not None:
        head["id"] = req.id
    content, header_length = await asyncio.to_thread(encode_response, head, outputs, stacked)
    if header_length is None:
        return Response(content, media_type="application/json")
    return Response(
        content,
        media_type="application/octet-stream",
        headers={BINARY_HEADER: str(header_length)},
    )


@router.post(
    "/repository/index",
    response_model=list[RepositoryModel],
    summary="The store's models and their state (Triton's repository extension)",
    responses=_error_docs({400: "a body that is not an index request"}),
)
async def repository_index(
    request: Request, body: RepositoryIndexRequest | None = None
) -> list[RepositoryModel]:
    rt = _runtime(request)
    only_ready = body.ready if body is not None else False
    entries = []
    for name, model in sorted(rt.store.models.items()):
        ok = rt.ready and rt.workers[name].alive
        if only_ready and not ok:
            continue
        entries.append(
            RepositoryModel(
                name=name,
                version=str(model.version),
                state="READY" if ok else "UNAVAILABLE",
                reason="" if ok else "warming up or its worker stopped",
            )
        )
    return entries


@router.api_route("/{path:path}", methods=["GET", "POST"], include_in_schema=False)
async def unknown_v2_path(path: str) -> Response:
    return JSONResponse({"error": f"no v2 endpoint {echo('/v2/' + path)}"}, status_code=404)
