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
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from service.errors import DepthError, InputError, ValidationFailed, echo
from service.io.camera import Camera, parse_camera
from service.io.images import decode_depth, decode_rgb
from service.pipeline.runner import GivenBox, PosePipeline, PoseQuery, check_deadline
from service.settings import LimitSettings

MAX_OBJECTS = 256
MAX_OBJECT_NAME = 64


class BoxIn(BaseModel):
    """A detection given by the caller: the pose stage runs on it instead of the detector's."""

    model_config = ConfigDict(extra="forbid", strict=True)
    bbox_xyxy: list[Annotated[float, Field(allow_inf_nan=False)]] = Field(
        min_length=4, max_length=4, description="x0, y0, x1, y1 in image pixels, inside the image"
    )
    object: int | str = Field(description="object id or name of the pipeline's object set")


class PoseOptions(BaseModel):
    """Options shared by the multipart and JSON forms of a pose request.

    Strict: a number must be a number (not "5", not true), in both body forms; the multipart
    reader parses a numeric field's text as a JSON number first (``service/api/requests.py``).
    """

    model_config = ConfigDict(extra="forbid", strict=True)
    pipeline: str | None = Field(
        default=None, description="pipeline name; default pipeline if unset"
    )
    objects: list[int | str] | None = Field(
        default=None, description="object ids or names to keep (all if unset)"
    )
    min_confidence: float = Field(default=0.0, ge=0.0, le=1.0)
    max_detections: int | None = Field(default=None, ge=1)
    refine: Literal["none", "icp"] | None = Field(
        default=None,
        description="icp: refine each pose on the depth points of its box; none: do not; "
        "unset: the pipeline's default (its `refine`, applied when the request has depth)",
    )
    timeout_ms: int | None = Field(default=None, ge=1, description="deadline for this request")
    boxes: list[BoxIn] | None = Field(
        default=None,
        description="detections to estimate poses for, instead of the detector's (at most "
        "max_detections); their poses have detection_score 1",
    )
    size_m: float | None = Field(
        default=None,
        gt=0,
        le=100,
        allow_inf_nan=False,
        description="category-level objects: the object's size along its scale axis (the "
        "height for the bundled categories), metres; the translation assumes it",
    )

    @field_validator("objects")
    @classmethod
    def _objects_are_listed(cls, value: list[int | str] | None) -> list[int | str] | None:
        """At least one entry (leave the field out for all objects), none empty."""
        if value is None:
            return None
        if not value:
            raise ValueError("give at least one object id or name, or leave the field out")
        if len(value) > MAX_OBJECTS:
            raise ValueError(f"at most {MAX_OBJECTS} entries, got {len(value)}")
        for i, item in enumerate(value):
            if isinstance(item, str) and not item.strip():
                raise ValueError(f"entry {i} is empty")
            if isinstance(item, str) and len(item) > MAX_OBJECT_NAME:
                raise ValueError(f"entry {i} is longer than {MAX_OBJECT_NAME} characters")
            if isinstance(item, int) and item < 0:
                raise ValueError(f"entry {i} is a negative id")
        return value


def validation_failed(exc: ValidationError) -> ValidationFailed:
    """The first validation error, as a 422 naming its field."""
    err = exc.errors()[0]
    loc = ".".join(str(p) for p in err["loc"]) or "body"
    if len(loc) > 64:  # an unknown key is part of the location
        loc = echo(loc)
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
    boxes: tuple[GivenBox, ...] | None = None
    refine: str = "none"


def _given_boxes(
    boxes: list[BoxIn], pipeline: PosePipeline, max_detections: int
) -> tuple[GivenBox, ...]:
    """The caller's boxes with their objects resolved to ids the pose model serves."""
    if len(boxes) > max_detections:
        raise ValidationFailed(
            f"boxes: {len(boxes)} boxes, over max_detections {max_detections}", field="boxes"
        )
    served = set(pipeline.pose_model.manifest.classes)
    names = [o.name for o in pipeline.objects.objects.values() if o.id in served]
    out = []
    for i, b in enumerate(boxes):
        field = f"boxes.{i}.object"
        try:
            (oid,) = pipeline.objects.resolve([str(b.object)])
        except ValueError as exc:
            raise ValidationFailed(f"{field}: {echo(str(exc), 400)}", field=field) from None
        if oid not in served:
            raise ValidationFailed(
                f"{field}: pipeline {pipeline.name!r} estimates no poses of {echo(str(b.object))} "
                f"(it serves {', '.join(names)})",
                field=field,
            )
        x0, y0, x1, y1 = b.bbox_xyxy
        out.append(GivenBox((x0, y0, x1, y1), oid))
    return tuple(out)


def check_boxes_in_image(boxes: tuple[GivenBox, ...], image_hw: tuple[int, int]) -> None:
    """Every box at least a pixel wide and high, inside the image; 422 naming the box."""
    h, w = image_hw
    for i, b in enumerate(boxes):
        x0, y0, x1, y1 = b.box_xyxy
        if not (x0 >= 0 and x0 + 1 <= x1 <= w and y0 >= 0 and y0 + 1 <= y1 <= h):
            field = f"boxes.{i}.bbox_xyxy"
            raise ValidationFailed(
                f"{field}: [{x0:g}, {y0:g}, {x1:g}, {y1:g}] is not a box of at least 1x1 px "
                f"inside the {w}x{h} image",
                field=field,
            )


def decode_frame(
    rgb: bytes,
    depth: bytes | None,
    camera: Mapping[str, Any],
    limits: LimitSettings,
    *,
    deadline: float | None = None,
) -> DecodedFrame:
    """Blocking: decode the images and check the camera against them; with a ``deadline``
    (``time.monotonic``), nothing more is decoded once it has passed.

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
        if deadline is not None:
            check_deadline(deadline, "decoding the depth image")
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
    timeout_ms = _timeout_ms(options, limits)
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
        except ValueError as exc:  # names the unknown entries, each at most 64 characters
            raise InputError(f"objects: {echo(str(exc), 400)}", field="objects") from None
    if options.refine not in (None, "none", "icp"):  # a model_construct()ed copy is not validated
        raise InputError(
            f"refine must be 'none' or 'icp', got {echo(options.refine)}", field="refine"
        )
    if not has_depth and pipeline.needs_depth:
        raise DepthError(
            f"pipeline {pipeline.name!r} ({pipeline.kind}) needs a depth image", field="depth"
        )
    if not has_depth and options.refine == "icp":
        raise DepthError("refine=icp needs a depth image", field="depth")
    # unset: the pipeline's default, which needs the depth it refines on
    refine = options.refine or (pipeline.manifest.refine if has_depth else "none")
    if options.size_m is not None and not any(
        pipeline.objects.objects[oid].scale_axis is not None
        for oid in pipeline.pose_model.manifest.classes
    ):
        raise InputError(
            f"size_m: pipeline {pipeline.name!r} has no category-level objects (their sizes "
            "are known)",
            field="size_m",
        )
    boxes = None
    if options.boxes is not None:
        boxes = _given_boxes(options.boxes, pipeline, max_det)
    return _Checked(timeout_ms, max_det, objects, boxes, refine)


def _timeout_ms(options: PoseOptions, limits: LimitSettings) -> int:
    timeout_ms = options.timeout_ms or limits.default_timeout_ms
    if timeout_ms > limits.max_timeout_ms:
        raise InputError(
            f"timeout_ms {timeout_ms} is over the limit of {limits.max_timeout_ms}",
            field="timeout_ms",
        )
    return timeout_ms


def request_deadline(options: PoseOptions, limits: LimitSettings, arrived: float) -> float:
    """When the request must be answered (``time.monotonic``): its arrival plus ``timeout_ms``
    (default ``limits.default_timeout_ms``); ``InputError`` when over ``limits.max_timeout_ms``.
    """
    return arrived + _timeout_ms(options, limits) / 1000.0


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
    arrived (``time.monotonic()``), from which its deadline counts. A request whose deadline
    has passed (while its body arrived, its URLs were fetched, or it waited for a thread) is
    refused before anything is decoded.
    """
    checked = check_options(options, limits, pipeline, has_depth=depth is not None)
    deadline = arrived + checked.timeout_ms / 1000.0
    check_deadline(deadline, "decoding the images")
    frame = decode_frame(rgb, depth, camera, limits, deadline=deadline)
    if checked.boxes is not None:
        check_boxes_in_image(checked.boxes, (frame.rgb.shape[0], frame.rgb.shape[1]))
    query = PoseQuery(
        rgb=frame.rgb,
        K=frame.camera.K(),
        deadline=deadline,
        depth_mm=frame.depth_mm,
        objects=checked.objects,
        min_confidence=options.min_confidence,
        max_detections=checked.max_detections,
        refine=checked.refine,
        boxes=checked.boxes,
        size_m=options.size_m,
    )
    return BuiltQuery(query, frame.decode_ms)
