"""Bytes -> ``PoseQuery``: the one way a request becomes a query, for every entry point.

HTTP (``service.api.routes``), the in-process pipeline (``service.inprocess``) and the benchmark
apps all call :func:`build_query`. It checks the options against the limits and the pipeline
first (cheap, and no image is decoded for a request that is refused), then decodes the images
and checks the camera against them, and returns the query with the decode time.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from service.errors import DepthError, InputError, ValidationFailed
from service.io.camera import Camera, parse_camera
from service.io.images import decode_depth, decode_rgb
from service.pipeline.runner import PosePipeline, PoseQuery
from service.settings import LimitSettings


class PoseOptions(BaseModel):
    """Options shared by the multipart and JSON forms of a pose request."""

    model_config = ConfigDict(extra="forbid")
    pipeline: str | None = Field(
        default=None, description="pipeline name; default pipeline if unset"
    )
    objects: list[int | str] | None = Field(
        default=None, description="object ids or names to keep (all if unset)"
    )
    min_confidence: float = Field(default=0.0, ge=0.0, le=1.0)
    max_detections: int | None = Field(default=None, ge=1)
    refine: Literal["none", "icp"] = "none"
    timeout_ms: int | None = Field(default=None, ge=1, description="deadline for this request")


def validation_failed(exc: ValidationError) -> ValidationFailed:
    """The first validation error, as a 422 naming its field."""
    err = exc.errors()[0]
    loc = ".".join(str(p) for p in err["loc"]) or "body"
    return ValidationFailed(f"{loc}: {err['msg']}", field=loc)


def parse_options(values: Mapping[str, Any]) -> PoseOptions:
    """Options from loose values (form fields, keyword arguments); ``ValidationFailed`` if bad."""
    try:
        return PoseOptions.model_validate(dict(values))
    except ValidationError as exc:
        raise validation_failed(exc) from None


@dataclass(frozen=True)
class DecodedFrame:
    """Decoded images: rgb (H, W, 3) uint8 RGB, depth_mm (H, W) float32 millimetres or None."""

    rgb: np.ndarray
    depth_mm: np.ndarray | None
    camera: Camera
    decode_ms: float


@dataclass(frozen=True)
class BuiltQuery:
    """A query ready for ``PosePipeline.estimate``, and the time spent decoding its images."""

    query: PoseQuery
    decode_ms: float


@dataclass(frozen=True)
class _Checked:
    timeout_ms: int
    max_detections: int
    objects: frozenset[int] | None


def decode_frame(
    rgb: bytes, depth: bytes | None, camera: Mapping[str, Any], limits: LimitSettings
) -> DecodedFrame:
    """Blocking: decode the images and check the camera against them.

    Args:
        rgb: PNG or JPEG bytes, 8-bit.
        depth: a 16-bit PNG in sensor units (times the camera's depth scale = mm) or a float
            ``.npy`` in metres, of the RGB image's size; or None.
        camera: {"fx", "fy", "cx", "cy"} in pixels, optional "depth_scale" (mm per PNG unit).
        limits: ``max_pixels`` caps both images.
    """
    t0 = time.perf_counter()
    img = decode_rgb(rgb, field="rgb", max_pixels=limits.max_pixels)
    hw = (img.shape[0], img.shape[1])
    cam = parse_camera(camera, image_hw=hw, field="camera")
    depth_mm = None
    if depth is not None:
        depth_mm = decode_depth(
            depth,
            field="depth",
            expected_hw=hw,
            max_pixels=limits.max_pixels,
            depth_scale_mm=cam.depth_scale_mm,
        ).depth_mm
    return DecodedFrame(img, depth_mm, cam, (time.perf_counter() - t0) * 1000.0)


def check_options(
    options: PoseOptions, limits: LimitSettings, pipeline: PosePipeline, *, has_depth: bool
) -> _Checked:
    """The request's options against the limits and the pipeline: deadline, detections,
    objects, and the depth the pipeline or the refinement needs."""
    timeout_ms = options.timeout_ms or limits.default_timeout_ms
    if timeout_ms > limits.max_timeout_ms:
        raise InputError(
            f"timeout_ms {timeout_ms} is over the limit of {limits.max_timeout_ms}",
            field="timeout_ms",
        )
    max_det = options.max_detections or limits.max_detections
    if max_det > limits.max_detections:
        raise InputError(
            f"max_detections {max_det} is over the limit of {limits.max_detections}",
            field="max_detections",
        )
    objects = None
    if options.objects:
        try:
            objects = frozenset(pipeline.objects.resolve([str(o) for o in options.objects]))
        except ValueError as exc:
            raise InputError(f"objects: {exc}", field="objects") from None
    if options.refine not in ("none", "icp"):  # a model_construct()ed copy is not validated
        raise InputError(f"refine must be 'none' or 'icp', got {options.refine!r}", field="refine")
    if not has_depth and pipeline.needs_depth:
        raise DepthError(
            f"pipeline {pipeline.name!r} ({pipeline.kind}) needs a depth image", field="depth"
        )
    if not has_depth and options.refine == "icp":
        raise DepthError("refine=icp needs a depth image", field="depth")
    return _Checked(timeout_ms, max_det, objects)


def build_query(
    rgb: bytes,
    depth: bytes | None,
    camera: Mapping[str, Any],
    options: PoseOptions,
    *,
    limits: LimitSettings,
    pipeline: PosePipeline,
    arrived: float,
) -> BuiltQuery:
    """Blocking: check the options, decode the images, and build the query.

    ``pipeline`` is the one the options name, already resolved; ``arrived`` is when the request
    arrived (``time.monotonic()``), from which its deadline counts.
    """
    checked = check_options(options, limits, pipeline, has_depth=depth is not None)
    frame = decode_frame(rgb, depth, camera, limits)
    query = PoseQuery(
        rgb=frame.rgb,
        K=frame.camera.K(),
        deadline=arrived + checked.timeout_ms / 1000.0,
        depth_mm=frame.depth_mm,
        objects=checked.objects,
        min_confidence=options.min_confidence,
        max_detections=checked.max_detections,
        refine=options.refine,
    )
    return BuiltQuery(query, frame.decode_ms)
