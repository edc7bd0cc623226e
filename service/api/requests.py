"""HTTP request -> the raw parts of a pose query: multipart or JSON, uploads, URLs or base64.

This is the *fetch* step (read uploads, download URLs, decode base64), timed on its own; the
*decode* step and the limit checks are ``service.pipeline.query.build_query``, shared with the
in-process pipeline.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import json
import time
from dataclasses import dataclass
from typing import Any

from fastapi import Request
from pydantic import ValidationError
from starlette.datastructures import UploadFile

from service.errors import (
    CameraError,
    ImageDecodeError,
    InputError,
    SextantError,
    UnsupportedMediaType,
    ValidationFailed,
)
from service.io.fetch import UrlFetcher
from service.pipeline.query import (
    PoseOptions,
    parse_options,
    validation_failed,
)
from service.settings import Settings

from .schemas import PoseRequestJSON

_OPTION_FIELDS = set(PoseOptions.model_fields)
_MULTIPART_FIELDS = _OPTION_FIELDS | {"rgb", "depth", "camera"}


@dataclass(frozen=True)
class RawPose:
    rgb: bytes
    depth: bytes | None
    camera: dict[str, Any]
    options: PoseOptions
    fetch_ms: float


def _json_field(
    text: str,
    expected: type,
    error: type[InputError],
    field: str,
    not_json: str,
    wrong: str | None = None,
) -> Any:
    """A form field holding JSON of the ``expected`` type; ``error`` naming ``field`` if not."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError:
        raise error(f"{field}: {not_json}", field=field) from None
    if not isinstance(value, expected):
        raise error(f"{field}: {wrong or not_json}", field=field)
    return value


def _split_objects(value: str) -> list[str]:
    value = value.strip()
    if value.startswith("["):
        items = _json_field(value, list, InputError, "objects", "not a JSON list")
        return [str(i) for i in items]
    return [v for v in (s.strip() for s in value.split(",")) if v]


async def _read_multipart(request: Request, settings: Settings) -> RawPose:
    t0 = time.perf_counter()
    try:
        form = await request.form(
            max_files=4, max_fields=32, max_part_size=settings.limits.max_request_bytes
        )
    except SextantError:  # the body cap, raised while streaming
        raise
    except Exception as exc:
        raise InputError(f"unreadable multipart body ({exc})", field="body") from None
    try:
        unknown = sorted(set(form.keys()) - _MULTIPART_FIELDS)
        if unknown:
            raise ValidationFailed(f"unknown form field(s): {', '.join(unknown)}", field=unknown[0])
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
        if isinstance(cam_text, UploadFile):
            cam_text = (await cam_text.read()).decode("utf-8", errors="replace")
        camera = _json_field(
            cam_text, dict, CameraError, "camera", "not valid JSON", "must be a JSON object"
        )
        values: dict[str, Any] = {}
        for key in _OPTION_FIELDS:
            v = form.get(key)
            if v is None or isinstance(v, UploadFile) or v == "":
                continue
            values[key] = _split_objects(v) if key == "objects" else v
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


async def _read_json(request: Request, fetcher: UrlFetcher) -> RawPose:
    t0 = time.perf_counter()
    body = await request.body()
    try:
        raw = json.loads(body)
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise InputError("the body is not valid JSON", field="body") from None
    try:
        req = PoseRequestJSON.model_validate(raw)
    except ValidationError as exc:
        raise validation_failed(exc) from None

    async def source(name: str, required: bool) -> bytes | None:
        url, b64 = getattr(req, f"{name}_url"), getattr(req, f"{name}_base64")
        if url is not None and b64 is not None:
            raise InputError(f"give {name}_url or {name}_base64, not both", field=f"{name}_url")
        if url is not None:
            return await fetcher.fetch(url, field=f"{name}_url")
        if b64 is not None:
            return _b64(b64, f"{name}_base64")
        if required:
            raise InputError(f"the body needs {name}_url or {name}_base64", field=f"{name}_url")
        return None

    rgb, depth = await asyncio.gather(source("rgb", True), source("depth", False))
    camera = req.camera.model_dump(exclude_none=True)
    options = PoseOptions.model_validate(req.model_dump(include=_OPTION_FIELDS))
    return RawPose(rgb, depth, camera, options, (time.perf_counter() - t0) * 1000.0)  # type: ignore[arg-type]


async def read_pose_request(request: Request, settings: Settings, fetcher: UrlFetcher) -> RawPose:
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if ctype == "multipart/form-data":
        return await _read_multipart(request, settings)
    if ctype == "application/json":
        return await _read_json(request, fetcher)
    raise UnsupportedMediaType(
        f"content type {ctype or '(none)'!r} is not accepted; send multipart/form-data or "
        "application/json",
        field="content-type",
    )
