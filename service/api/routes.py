"""The endpoints. Handlers only translate HTTP: read the body, build the query
(``service.pipeline.query``), run the pipeline, and shape the response."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Callable, Coroutine
from contextlib import asynccontextmanager
from dataclasses import asdict, dataclass
from typing import Any, TypeVar

import numpy as np
from fastapi import APIRouter, Request, Response
from fastapi.responses import JSONResponse

from service.api.render import draw_poses, encode_png
from service.api.requests import read_pose_request
from service.api.schemas import (
    BatchingOut,
    BatchOut,
    Health,
    ImageInfo,
    ModelOut,
    ModelsResponse,
    ObjectOut,
    PipelineOut,
    PipelineRef,
    PoseOut,
    PoseRequestJSON,
    PoseResponse,
    SolverOut,
    TensorOut,
    Timings,
)
from service.errors import ClientDisconnected, Overloaded, UnknownPipeline, echo
from service.io.images import decoded_bytes
from service.pipeline.query import BuiltQuery, build_query
from service.pipeline.runner import PipelineResult, PoseEstimate, PosePipeline
from service.runtime import Runtime
from service.store.loader import LoadedModel

T = TypeVar("T")

router = APIRouter()

# the schema sits under the media type the problems are served with (app.py adds ``Problem``)
_PROBLEM: dict[str, Any] = {
    "content": {"application/problem+json": {"schema": {"$ref": "#/components/schemas/Problem"}}}
}
_POSE_ERRORS: dict[int | str, dict[str, Any]] = {
    s: {**_PROBLEM, "description": d}
    for s, d in {
        400: "unreadable image, bad camera, depth of another size, refused URL",
        401: "missing or wrong API key (when keys are configured)",
        404: "unknown pipeline",
        408: "the body did not arrive within http.body_timeout_s",
        413: "body or image too large",
        415: "unsupported media type",
        422: "validation failed",
        503: "a queue or the decode budget is full, the models are still warming up, or the "
        "server is stopping (see Retry-After)",
        504: "deadline exceeded",
    }.items()
}

_MULTIPART_SCHEMA = {
    "type": "object",
    "required": ["rgb", "camera"],
    "properties": {
        "rgb": {"type": "string", "format": "binary", "description": "PNG or JPEG, 8-bit"},
        "depth": {
            "type": "string",
            "format": "binary",
            "description": "16-bit PNG in depth units, or float32 .npy in metres",
        },
        "camera": {
            "type": "string",
            "description": 'JSON: {"fx", "fy", "cx", "cy", optional "depth_scale" (mm/unit)}',
        },
        "pipeline": {"type": "string"},
        "objects": {"type": "string", "description": "comma-separated ids or names"},
        "min_confidence": {"type": "number", "minimum": 0, "maximum": 1},
        "max_detections": {"type": "integer", "minimum": 1},
        "refine": {
            "type": "string",
            "enum": ["none", "icp"],
            "description": "unset: the pipeline's default refine (GET /v1/models)",
        },
        "timeout_ms": {"type": "integer", "minimum": 1},
        "boxes": {
            "type": "string",
            "description": "JSON list of detections to use instead of the detector's: "
            '[{"bbox_xyxy": [x0, y0, x1, y1], "object": id or name}]',
        },
        "size_m": {"type": "number", "exclusiveMinimum": 0, "maximum": 100},
    },
}
_POSE_BODY = {
    "requestBody": {
        "required": True,
        "content": {
            "multipart/form-data": {"schema": _MULTIPART_SCHEMA},
            "application/json": {"schema": {"$ref": "#/components/schemas/PoseRequestJSON"}},
        },
    }
}


def _runtime(request: Request) -> Runtime:
    return request.app.state.runtime


async def _until_disconnect(request: Request) -> None:
    while True:
        message = await request.receive()
        if message["type"] == "http.disconnect":
            return


async def _unless_disconnected(request: Request, work: Coroutine[Any, Any, T]) -> T:
    """Run ``work``; if the client goes away first, cancel it so its queued items are dropped
    (``ClientDisconnected``: a 499 in the metrics, logged at info)."""
    task = asyncio.ensure_future(work)
    watcher = asyncio.ensure_future(_until_disconnect(request))
    try:
        await asyncio.wait({task, watcher}, return_when=asyncio.FIRST_COMPLETED)
        if not task.done():
            raise ClientDisconnected("the client went away before its poses were ready")
        return task.result()
    finally:
        watcher.cancel()
        if not task.done():  # the client left, or this request was cancelled (shutdown)
            task.cancel()
            # the cancelled task may still end with its own error; nobody waits for it
            task.add_done_callback(lambda t: t.cancelled() or t.exception())


@dataclass(frozen=True)
class _Served:
    built: BuiltQuery
    pipeline: PosePipeline
    result: PipelineResult
    fetch_ms: float
    total_ms: float


@asynccontextmanager
async def _run_pose(request: Request) -> AsyncIterator[_Served]:
    """Read the body, build the query, run the pipeline: the part both pose endpoints share.

    The decoded images are reserved against the runtime's decode budget (503 when it is full)
    from before they are decoded until the endpoint has answered.
    """
    rt = _runtime(request)
    if not rt.ready:
        raise Overloaded("the models are still warming up", retry_after_s=2)
    raw = await read_pose_request(request, rt.settings, request.app.state.fetcher)
    pipeline = rt.pipeline(raw.options.pipeline)
    # the headers are parsed in a thread: a crafted JPEG makes even that take a while
    limits = rt.settings.limits
    cost = await asyncio.to_thread(decoded_bytes, raw.rgb, raw.depth, max_pixels=limits.max_pixels)
    with rt.decode_budget.reserve(cost):
        built = await asyncio.to_thread(
            build_query,
            raw.rgb,
            raw.depth,
            raw.camera,
            raw.options,
            limits=rt.settings.limits,
            pipeline=pipeline,
            arrived=request.state.started,
        )
        result = await _unless_disconnected(request, pipeline.estimate(built.query))
        total_ms = (time.monotonic() - request.state.started) * 1000.0
        metrics = request.app.state.metrics
        stage_ms = {"fetch": raw.fetch_ms, "decode": built.decode_ms, **result.timings_ms}
        for stage, ms in stage_ms.items():
            metrics.stage_latency.labels(stage).observe(ms / 1000.0)
        metrics.poses.labels(pipeline.name).inc(len(result.poses))
        yield _Served(built, pipeline, result, raw.fetch_ms, total_ms)


def _pose_route(path: str, summary: str, **kw: Any) -> Callable[[Any], Any]:
    """A POST route taking the pose request body (multipart or JSON)."""
    return router.post(path, openapi_extra=_POSE_BODY, summary=summary, tags=["pose"], **kw)


def _pose_out(p: PoseEstimate) -> PoseOut:
    return PoseOut(
        object_id=p.object_id,
        object_name=p.object_name,
        confidence=round(p.confidence, 6),
        detection_score=round(p.detection_score, 6),
        bbox_xyxy=[round(v, 2) for v in p.bbox_xyxy],
        rotation=np.round(p.R_cam_from_obj, 7).tolist(),
        translation_m=np.round(p.t_cam_from_obj_m, 7).tolist(),
        quaternion_xyzw=np.round(p.quaternion_xyzw, 7).tolist(),
        cuboid_px=np.round(p.cuboid_px, 2).tolist(),
        size_m=list(p.size_m) if p.size_m is not None else None,
        solver=SolverOut(**asdict(p.solver)),
    )


@_pose_route(
    "/v1/pose",
    "Estimate the 6D poses of the objects in an image",
    response_model=PoseResponse,
    responses=_POSE_ERRORS,
)
async def estimate_pose(request: Request) -> PoseResponse:
    async with _run_pose(request) as served:
        pipeline, result, rgb = served.pipeline, served.result, served.built.query.rgb
    return PoseResponse(
        request_id=request.state.request_id,
        pipeline=PipelineRef(
            name=pipeline.name,
            version=pipeline.manifest.version,
            detector=pipeline.detector.manifest.name,
            pose_model=pipeline.pose_model.manifest.name,
            kind=pipeline.kind,
        ),
        image=ImageInfo(width=rgb.shape[1], height=rgb.shape[0]),
        poses=[_pose_out(p) for p in result.poses],
        timings_ms=Timings(
            fetch=served.fetch_ms,
            decode=served.built.decode_ms,
            total=served.total_ms,
            **result.timings_ms,  # preprocess, queue_wait, detect, pose, solve, refine
        ),
        batch=BatchOut(detector=result.batch_detector, pose=result.batch_pose),
    )


@_pose_route(
    "/v1/pose/render",
    "Draw the estimated poses (cuboid, axes, label) onto the image",
    responses={
        200: {"content": {"image/png": {}}, "description": "the image with poses drawn"},
        **_POSE_ERRORS,
    },
    response_class=Response,
)
async def render_pose(request: Request) -> Response:
    async with _run_pose(request) as served:
        q = served.built.query
        sizes = {
            o.id: min(o.box_mm["size_x"], o.box_mm["size_y"], o.box_mm["size_z"])
            for o in served.pipeline.objects.objects.values()
        }
        png = await asyncio.to_thread(
            lambda: encode_png(draw_poses(q.rgb, served.result.poses, q.K, sizes))
        )
    return Response(content=png, media_type="image/png")


def _model_out(rt: Runtime, m: LoadedModel) -> ModelOut:
    cfg = rt.batch_configs[m.manifest.name]
    return ModelOut(
        name=m.manifest.name,
        role=m.manifest.role,
        kind=m.manifest.kind,
        version=m.version,
        input_size=list(m.manifest.preprocess.input_size),
        inputs=[TensorOut(**t.model_dump()) for t in m.manifest.inputs],
        outputs=[TensorOut(**t.model_dump()) for t in m.manifest.outputs],
        batching=BatchingOut(
            max_batch_size=cfg.max_batch_size,
            max_delay_ms=cfg.max_delay_ms,
            queue_size=cfg.queue_size,
        ),
        execution_provider=getattr(m.session, "execution_provider", None),
    )


def _pipeline_out(rt: Runtime, p: PosePipeline) -> PipelineOut:
    return PipelineOut(
        name=p.name,
        version=p.manifest.version,
        default=p.name == rt.store.default_pipeline,
        description=p.manifest.description,
        kind=p.kind,
        needs_depth=p.needs_depth,
        refine=p.manifest.refine,
        detector=_model_out(rt, p.detector),
        pose_model=_model_out(rt, p.pose_model),
        object_set=p.objects.name,
        source=p.manifest.source,
        licence=p.manifest.licence,
        objects=[
            ObjectOut(
                id=o.id,
                name=o.name,
                diameter_mm=o.diameter_mm,
                symmetric=o.symmetric,
                max_instances=p.max_instances.get(o.id),
                scale_axis="xyz"[o.scale_axis] if o.scale_axis is not None else None,
                default_size_m=(
                    float(o.box_size_mm[o.scale_axis]) / 1000.0
                    if o.scale_axis is not None
                    else None
                ),
            )
            for o in p.objects.objects.values()
            if o.id in p.pose_model.manifest.classes
        ],
    )


@router.get(
    "/v1/models",
    response_model=ModelsResponse,
    tags=["models"],
    summary="Pipelines, their models, batching settings and objects",
)
async def list_models(request: Request) -> ModelsResponse:
    rt = _runtime(request)
    return ModelsResponse(
        default_pipeline=rt.store.default_pipeline,
        pipelines=[_pipeline_out(rt, p) for _, p in sorted(rt.pipelines.items())],
    )


@router.get(
    "/v1/models/{name}",
    response_model=PipelineOut,
    tags=["models"],
    responses={404: {**_PROBLEM, "description": "unknown pipeline"}},
    summary="One pipeline",
)
async def get_model(request: Request, name: str) -> PipelineOut:
    rt = _runtime(request)
    if name not in rt.pipelines:
        raise UnknownPipeline(
            f"no pipeline {echo(name)}; available: {', '.join(sorted(rt.pipelines))}",
            field="name",
        )
    return _pipeline_out(rt, rt.pipelines[name])


@router.get("/healthz", response_model=Health, tags=["ops"], summary="Liveness")
async def healthz() -> Health:
    return Health(status="ok")


@router.get(
    "/readyz",
    response_model=Health,
    tags=["ops"],
    summary="Readiness",
    responses={503: {"model": Health, "description": "models not loaded/warmed up yet"}},
)
async def readyz(request: Request) -> Response:
    if _runtime(request).ready:
        return JSONResponse({"status": "ready"})
    return JSONResponse({"status": "warming up"}, status_code=503, headers={"Retry-After": "2"})


@router.get(
    "/metrics",
    tags=["ops"],
    summary="Prometheus metrics",
    responses={200: {"content": {"text/plain": {}}, "description": "exposition format"}},
    response_class=Response,
)
async def metrics(request: Request) -> Response:
    return Response(
        request.app.state.metrics.render(), media_type="text/plain; version=0.0.4; charset=utf-8"
    )


__all__ = ["router", "PoseRequestJSON"]
