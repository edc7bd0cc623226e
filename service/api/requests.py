"""HTTP request -> the raw parts of a pose query: multipart or JSON, uploads, URLs or base64.

This is the *fetch* step (read uploads, download URLs, decode base64), timed on its own; the
*decode* step and the limit checks are ``service.pipeline.query.build_query``, shared with the
in-process pipeline.

Both body forms follow one rule (README, "Request"; docs/reliability.md): every JSON text (the
JSON body, the ``camera`` field, a JSON-valued option) is read by
``service.io.json_input.load_json``; an option has its JSON type in both forms, a multipart
option's text being read as that JSON value (``max_detections=5``, not ``max_detections="5"``
or ``true``); a field given twice, an option sent as a file part, and an empty entry in
``objects`` are refused with a 422 naming the field. An empty multipart field counts as absent
(JSON's null). Camera errors are 400 ``invalid-camera`` in both forms. URLs are fetched under
the request's deadline.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import time
import types
import typing
from dataclasses import dataclass
from typing import Any, Literal

from fastapi import Request
from pydantic import ValidationError
from starlette.datastructures import UploadFile
from starlette.requests import ClientDisconnect

from service.errors import (
    CameraError,
    ClientDisconnected,
    ImageDecodeError,
    InputError,
    SextantError,
    UnsupportedMediaType,
    ValidationFailed,
    echo,
)
from service.io.fetch import UrlFetcher
from service.io.json_input import load_json
from service.pipeline.query import (
    PoseOptions,
    parse_options,
    request_deadline,
    validation_failed,
)
from service.settings import Settings

from .schemas import PoseRequestJSON

_OPTION_FIELDS = set(PoseOptions.model_fields)
_MULTIPART_FIELDS = _OPTION_FIELDS | {"rgb", "depth", "camera"}


def _takes_text(annotation: Any) -> bool:
    """Whether an option's type takes a string as it is (else a form field holds JSON)."""
    if annotation is str:
        return True
    args = typing.get_args(annotation)
    if typing.get_origin(annotation) is Literal:
        return all(isinstance(a, str) for a in args)
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return any(_takes_text(a) for a in args if a is not type(None))
    return False


# options whose form text is the value itself; the others' text is read as JSON
_TEXT_OPTIONS = {n for n, f in PoseOptions.model_fields.items() if _takes_text(f.annotation)}


@dataclass(frozen=True)
class RawPose:
    rgb: bytes
    depth: bytes | None
    camera: dict[str, Any]
    options: PoseOptions
    fetch_ms: float


def _json_field(
    text: str | bytes,
    expected: type,
    error: type[InputError],
    field: str,
    not_json: str,
    wrong: str | None = None,
) -> Any:
    """A form field holding JSON of the ``expected`` type; ``error`` naming ``field`` if not."""
    value = load_json(text, field=field, error=error)
    if not isinstance(value, expected):
        raise error(f"{field}: {wrong or not_json}", field=field)
    return value


def _split_objects(value: str) -> list[Any]:
    """A JSON list, or comma-separated ids and names (an empty entry is kept, and refused)."""
    value = value.strip()
    if value.startswith("["):
        items: list[Any] = _json_field(value, list, ValidationFailed, "objects", "not a JSON list")
        return items
    return [s.strip() for s in value.split(",")]


def _form_option(key: str, value: Any) -> Any:
    """A multipart option's text as the value its JSON form carries."""
    if not isinstance(value, str):  # already read
        return value
    if key == "objects":
        return _split_objects(value)
    if key in _TEXT_OPTIONS:
        return value
    return load_json(value, field=key, error=ValidationFailed)


async def _read_multipart(request: Request, settings: Settings) -> RawPose:
    t0 = time.perf_counter()
    try:
        form = await request.form(
            max_files=4, max_fields=32, max_part_size=settings.limits.max_request_bytes
        )
    except SextantError:  # the body cap, raised while streaming
        raise
    except ClientDisconnect:
        raise ClientDisconnected("the client went away while sending the body") from None
    except Exception as exc:
        raise InputError(
            f"unreadable multipart body ({echo(str(exc), 200)})", field="body"
        ) from None
    try:
        unknown = sorted(set(form.keys()) - _MULTIPART_FIELDS)
        if unknown:
            names = ", ".join(echo(u) for u in unknown[:5])
            raise ValidationFailed(f"unknown form field(s): {names}", field=unknown[0])
        for key in form:
            if len(form.getlist(key)) > 1:
                raise ValidationFailed(f"the form field {key!r} is given more than once", field=key)
        files: dict[str, bytes] = {}
        for name in ("rgb", "depth"):
            part = form.get(name)
            if part is None:
                continue
            if isinstance(part, UploadFile):
                files[name] = await part.read()
            else:
                files[name] = part.encode("latin-1", errors="replace")
        if "rgb" not in files:
            raise InputError("the form needs a file field 'rgb'", field="rgb")
        cam_text = form.get("camera")
        if cam_text is None:
            raise CameraError(
                "the form needs a field 'camera' (JSON: fx, fy, cx, cy)", field="camera"
            )
        # a JSON file is fine for the camera
        cam = await cam_text.read() if isinstance(cam_text, UploadFile) else cam_text
        camera = _json_field(
            cam, dict, CameraError, "camera", "not valid JSON", "must be a JSON object"
        )
        values: dict[str, Any] = {}
        for key in _OPTION_FIELDS:
            v = form.get(key)
            if isinstance(v, UploadFile):
                raise ValidationFailed(f"{key} must be a text field, not a file", field=key)
            if v is None or v == "":
                continue
            if key == "boxes":  # JSON text: [{"bbox_xyxy": [x0, y0, x1, y1], "object": ...}]
                v = _json_field(v, list, ValidationFailed, "boxes", "not a JSON list of boxes")
            values[key] = _form_option(key, v)
        options = parse_options(values)
    finally:
        await form.close()
    return RawPose(
        files["rgb"], files.get("depth"), camera, options, (time.perf_counter() - t0) * 1000.0
    )


def _b64(value: str, field: str) -> bytes:
    if "," in value[:64] and value.startswith("data:"):
        value = value.split(",", 1)[1]
    try:
        return base64.b64decode(value, validate=True)
    except (binascii.Error, ValueError):
        raise ImageDecodeError(f"{field}: not valid base64", field=field) from None


async def _read_json(request: Request, settings: Settings, fetcher: UrlFetcher) -> RawPose:
    t0 = time.perf_counter()
    try:
        body = await request.body()
    except ClientDisconnect:
        raise ClientDisconnected("the client went away while sending the body") from None
    try:
        raw = load_json(body, field="body", path_error=ValidationFailed, path_prefix="")
        try:
            req = PoseRequestJSON.model_validate(raw)
        except ValidationError as exc:
            raise validation_failed(exc) from None
    except ValidationFailed as exc:
        if exc.field and exc.field.split(".")[0] == "camera":  # as the form's camera field
            raise CameraError(exc.detail, field=exc.field) from None
        raise
    options = PoseOptions.model_validate(req.model_dump(include=_OPTION_FIELDS))
    deadline = request_deadline(options, settings.limits, request.state.started)

    async def source(name: str, required: bool) -> bytes | None:
        url, b64 = getattr(req, f"{name}_url"), getattr(req, f"{name}_base64")
        if url is not None and b64 is not None:
            raise InputError(f"give {name}_url or {name}_base64, not both", field=f"{name}_url")
        if url is not None:
            return await fetcher.fetch(url, field=f"{name}_url", deadline=deadline)
        if b64 is not None:
            return _b64(b64, f"{name}_base64")
        if required:
            raise InputError(f"the body needs {name}_url or {name}_base64", field=f"{name}_url")
        return None

    rgb, depth = await asyncio.gather(source("rgb", True), source("depth", False))
    camera = req.camera.model_dump(exclude_none=True)
    return RawPose(rgb, depth, camera, options, (time.perf_counter() - t0) * 1000.0)  # type: ignore[arg-type]


async def read_pose_request(request: Request, settings: Settings, fetcher: UrlFetcher) -> RawPose:
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype == "multipart/form-data":
        return await _read_multipart(request, settings)
    if ctype == "application/json":
        return await _read_json(request, settings, fetcher)
    raise UnsupportedMediaType(
        f"content type {echo(ctype or '(none)')} is not accepted; send multipart/form-data or "
        "application/json",
        field="content-type",
    )
