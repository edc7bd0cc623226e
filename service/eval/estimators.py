"""The two estimators ``sextant eval`` can run: the HTTP service, and the pipeline in process.

Both return the :class:`~service.eval.runner.Estimator` callable ``(rgb_bytes, depth_bytes |
None, camera) -> [Estimate]``. The HTTP one posts multipart to ``URL/v1/pose`` (fields ``rgb``,
optional ``depth``, ``camera`` as JSON text, optional ``pipeline``) and converts the response's
``translation_m`` to mm; its transport is injectable (``httpx.MockTransport`` in tests).
"""

from __future__ import annotations

import importlib
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import httpx

from service.errors import (
    GeometryError,
    InferenceError,
    InputError,
    Overloaded,
    SextantError,
    UnknownPipeline,
)
from service.eval.runner import Estimate, pose_to_estimate

__all__ = ["http_estimator", "inprocess_estimator", "EstimatorUnavailable"]

EstimatorFn = Callable[[bytes, bytes | None, dict[str, float]], Sequence[Any]]


class EstimatorUnavailable(SextantError):
    """The requested estimator cannot be built (module missing, service unreachable)."""

    title = "Estimator unavailable"


def _mime(data: bytes) -> tuple[str, str]:
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "image.png", "image/png"
    if data[:2] == b"\xff\xd8":
        return "image.jpg", "image/jpeg"
    return "image.bin", "application/octet-stream"


def _problem_detail(r: httpx.Response) -> str:
    try:
        body = r.json()
        return str(body.get("detail") or body.get("title") or r.text[:200])
    except ValueError:
        return r.text[:200]


def http_estimator(
    url: str,
    *,
    pipeline: str | None = None,
    api_key: str | None = None,
    timeout_s: float = 60.0,
    retries_503: int = 3,
    transport: httpx.BaseTransport | None = None,
) -> EstimatorFn:
    """An estimator that calls a running Sextant service at ``url`` (e.g. http://127.0.0.1:8080).

    A 422 answer (no pose solved) raises GeometryError, other 4xx InputError, 5xx
    InferenceError: the runner counts these as images without estimates. A 503 is retried
    ``retries_503`` times after its Retry-After (at most 2 s). A connection failure raises
    EstimatorUnavailable, which stops the run.
    """
    headers = {"X-API-Key": api_key} if api_key else {}
    client = httpx.Client(
        base_url=url.rstrip("/"), timeout=timeout_s, headers=headers, transport=transport
    )

    def estimate(rgb: bytes, depth: bytes | None, camera: dict[str, float]) -> list[Estimate]:
        name, mime = _mime(rgb)
        files: dict[str, tuple[str, bytes, str]] = {"rgb": (name, rgb, mime)}
        if depth is not None:
            files["depth"] = ("depth.png", depth, "image/png")
        data = {"camera": json.dumps(camera)}
        if pipeline:
            data["pipeline"] = pipeline
        for attempt in range(retries_503 + 1):
            try:
                r = client.post("/v1/pose", files=files, data=data)
            except httpx.TransportError as exc:
                raise EstimatorUnavailable(f"cannot reach {url}: {exc}") from exc
            if r.status_code != 503 or attempt == retries_503:
                break
            time.sleep(min(2.0, float(r.headers.get("Retry-After", "1") or 1)))
        if r.status_code == 422:
            raise GeometryError(_problem_detail(r))
        if r.status_code == 404 and pipeline:
            raise UnknownPipeline(_problem_detail(r))
        if r.status_code == 503:
            raise Overloaded(_problem_detail(r))
        if 400 <= r.status_code < 500:
            raise InputError(f"HTTP {r.status_code}: {_problem_detail(r)}")
        if r.status_code >= 500:
            raise InferenceError(f"HTTP {r.status_code}: {_problem_detail(r)}")
        try:
            body = r.json()
            timings = {k: float(v) for k, v in (body.get("timings_ms") or {}).items()}
            return [
                pose_to_estimate(
                    int(p["object_id"]),
                    float(p["confidence"]),
                    p["rotation"],
                    p["translation_m"],
                    timings,
                )
                for p in body["poses"]
            ]
        except (ValueError, KeyError, TypeError) as exc:
            raise InferenceError(f"unexpected response from {url}: {exc}") from exc

    return estimate


def inprocess_estimator(store_dir: str | Path, pipeline_name: str | None) -> EstimatorFn:
    """The pipeline run in this process, from ``service.pipeline.inprocess.build_estimator``."""
    try:
        mod = importlib.import_module("service.pipeline.inprocess")
    except ImportError as exc:
        raise EstimatorUnavailable(
            "in-process evaluation needs service.pipeline.inprocess.build_estimator, which is "
            f"not available in this build ({exc}); run the server and use --url instead"
        ) from exc
    build = getattr(mod, "build_estimator", None)
    if build is None:
        raise EstimatorUnavailable("service.pipeline.inprocess has no build_estimator")
    est: EstimatorFn = build(store_dir, pipeline_name)
    return est
