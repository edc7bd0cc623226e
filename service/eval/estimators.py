"""The two estimators ``sextant eval`` can run: the HTTP service, and the pipeline in process.

Both return the :class:`~service.eval.runner.Estimator` callable ``(rgb_bytes, depth_bytes |
None, camera) -> [Estimate]``, translation in mm. The HTTP one talks to ``URL/v1/pose`` through
``service.client.SextantClient`` (the same request encoding as every other caller; its transport
is injectable, ``httpx.MockTransport`` in tests); the in-process one runs
``service.inprocess.InProcessPipeline``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import httpx

from service.client import Pose, PoseResult, SextantClient, SextantHTTPError
from service.errors import (
    GeometryError,
    InferenceError,
    InputError,
    Overloaded,
    SextantError,
    UnknownPipeline,
    ValidationFailed,
)
from service.eval.runner import Estimate, pose_to_estimate
from service.inprocess import InProcessPipeline
from service.pipeline.runner import PoseEstimate

__all__ = ["http_estimator", "inprocess_estimator", "EstimatorUnavailable"]

EstimatorFn = Callable[[bytes, bytes | None, dict[str, float]], Sequence[Any]]

# the longest wait a 503's Retry-After gets before the next try
MAX_RETRY_WAIT_S = 2.0


class EstimatorUnavailable(SextantError):
    """The requested estimator cannot be used (service unreachable): the run stops."""

    title = "Estimator unavailable"


# problem types (``/problems/<slug>``, service.api.problems) whose error class is not the
# one its status alone would give
_ERROR_BY_PROBLEM: dict[str, type[SextantError]] = {
    "pose-not-solved": GeometryError,
    "validation": ValidationFailed,
    "unknown-pipeline": UnknownPipeline,
}


def _domain_error(exc: SextantHTTPError) -> SextantError:
    """The service's answer as the error class it was raised as there."""
    detail = f"HTTP {exc.status}: {exc.detail or exc.title}"
    slug = (exc.type or "").rsplit("/", 1)[-1]
    if slug in _ERROR_BY_PROBLEM:
        return _ERROR_BY_PROBLEM[slug](detail, field=exc.field)
    if exc.status == 503:
        return Overloaded(detail)
    if 400 <= exc.status < 500:
        return InputError(detail, field=exc.field)
    return InferenceError(detail)


def _estimates(
    poses: Iterable[Pose | PoseEstimate], timings_ms: Mapping[str, float]
) -> list[Estimate]:
    """A client's or the pipeline's poses (translation in metres) as estimates in mm."""
    return [
        pose_to_estimate(
            p.object_id, p.confidence, p.R_cam_from_obj, p.t_cam_from_obj_m, timings_ms
        )
        for p in poses
    ]


def http_estimator(
    url: str,
    *,
    pipeline: str | None = None,
    api_key: str | None = None,
    timeout_s: float = 60.0,
    retries_503: int = 3,
    transport: httpx.BaseTransport | None = None,
    refine: str | None = None,
) -> EstimatorFn:
    """An estimator that calls a running Sextant service at ``url`` (e.g. http://127.0.0.1:8080).

    An error answer raises the class the service raised (by its problem type: GeometryError for
    a pose not solved, ValidationFailed, UnknownPipeline; else by status: InputError for a 4xx,
    Overloaded, InferenceError for a 5xx): the runner counts these as images without estimates.
    A 503 is retried ``retries_503`` times after its Retry-After (at most 2 s). A connection
    failure raises EstimatorUnavailable, which stops the run. ``refine``: the request option
    (None: the pipeline's default).
    """
    client = SextantClient(
        url.rstrip("/"), api_key=api_key, timeout_s=timeout_s, transport=transport
    )

    def post(rgb: bytes, depth: bytes | None, camera: dict[str, float]) -> PoseResult:
        attempt = 0
        while True:
            try:
                return client.estimate(rgb, depth, camera=camera, pipeline=pipeline, refine=refine)
            except httpx.TransportError as exc:
                raise EstimatorUnavailable(f"cannot reach {url}: {exc}") from exc
            except ValueError as exc:  # a 2xx body that is not a pose response
                raise InferenceError(f"unexpected response from {url}: {exc}") from exc
            except SextantHTTPError as exc:
                if exc.status != 503 or attempt == retries_503:
                    raise _domain_error(exc) from exc
                wait_s = 1.0 if exc.retry_after_s is None else exc.retry_after_s
            attempt += 1
            time.sleep(min(MAX_RETRY_WAIT_S, wait_s))

    def estimate(rgb: bytes, depth: bytes | None, camera: dict[str, float]) -> list[Estimate]:
        result = post(rgb, depth, camera)
        return _estimates(result.poses, asdict(result.timings_ms))

    return estimate


def inprocess_estimator(
    store_dir: str | Path, pipeline_name: str | None, refine: str | None = None
) -> EstimatorFn:
    """The pipeline run in this process on the model store ``store_dir``; ``refine``: the
    request option (None: the pipeline's default)."""
    runner = InProcessPipeline(store_dir, pipeline_name)

    def estimate(rgb: bytes, depth: bytes | None, camera: dict[str, float]) -> list[Estimate]:
        result, decode_ms = runner.estimate_bytes(rgb, depth, camera, refine=refine)
        return _estimates(result.poses, {**result.timings_ms, "decode": decode_ms})

    return estimate
