"""Request encoding: images (bytes, paths, numpy arrays), the camera, the options, multipart."""

from __future__ import annotations

import io
import json
import secrets
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypedDict, Unpack

import numpy as np

ImageInput = bytes | bytearray | memoryview | str | Path | np.ndarray

_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_NPY_MAGIC = b"\x93NUMPY"
_NPY_MIME = "application/octet-stream"


class PoseRequestOptions(TypedDict, total=False):
    """The options of a pose request (the server's ``PoseOptions``); None = the server default.

    objects: ids or names, a list or a comma-separated string; refine: True/"icp" or
    False/"none"; timeout_ms: the request's deadline on the server; boxes: detections to use
    instead of the detector's, each ``{"bbox_xyxy": [x0, y0, x1, y1], "object": id or name}``
    (image pixels); size_m: a category-level object's size along its scale axis, metres.
    """

    pipeline: str | None
    objects: Sequence[int | str] | str | None
    min_confidence: float | None
    max_detections: int | None
    refine: bool | str | None
    timeout_ms: int | None
    boxes: Sequence[Mapping[str, Any]] | None
    size_m: float | None


def _objects_field(value: Any) -> str:
    return value if isinstance(value, str) else ",".join(map(str, value))


def _refine_field(value: Any) -> str:
    return ("icp" if value else "none") if isinstance(value, bool) else str(value)


def _boxes_field(value: Any) -> str:
    return json.dumps(
        [{"bbox_xyxy": [float(v) for v in b["bbox_xyxy"]], "object": b["object"]} for b in value]
    )


# how each option is written as a form field
_FORM_FIELD: dict[str, Callable[[Any], str]] = {
    "pipeline": str,
    "objects": _objects_field,
    "min_confidence": lambda v: repr(float(v)),
    "max_detections": lambda v: str(int(v)),
    "refine": _refine_field,
    "timeout_ms": lambda v: str(int(v)),
    "boxes": _boxes_field,
    "size_m": lambda v: repr(float(v)),
}


def _sniff_mime(data: bytes) -> tuple[str, str]:
    if data.startswith(_PNG_MAGIC):
        return "image.png", "image/png"
    if data.startswith(b"\xff\xd8"):
        return "image.jpg", "image/jpeg"
    if data.startswith(_NPY_MAGIC):
        return "depth.npy", _NPY_MIME
    return "image", "application/octet-stream"


def _png(arr: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", arr)
    if not ok:
        raise ValueError("OpenCV could not encode the array as PNG")
    return buf.tobytes()


def _read_bytes(value: ImageInput) -> bytes:
    if isinstance(value, bytes | bytearray | memoryview):
        return bytes(value)
    if isinstance(value, str | Path):
        return Path(value).read_bytes()
    raise TypeError(f"expected bytes, a path or a numpy array, got {type(value).__name__}")


def encode_rgb(rgb: ImageInput) -> tuple[str, bytes, str]:
    """(filename, bytes, media type) of an RGB input: bytes, a path, or uint8 (H, W, 3) RGB."""
    if isinstance(rgb, np.ndarray):
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"rgb array must be uint8 (H, W, 3) RGB, got {rgb.dtype} {rgb.shape}")
        return "rgb.png", _png(np.ascontiguousarray(rgb[:, :, ::-1])), "image/png"
    data = _read_bytes(rgb)
    name, mime = _sniff_mime(data)
    return name, data, mime


def encode_depth(depth: ImageInput) -> tuple[str, bytes, str]:
    """A depth input: bytes (16-bit PNG or ``.npy``), a path, uint16 (H, W) in sensor units, or
    float (H, W) in metres; ``.npy`` goes as ``depth.npy``, anything else as ``depth.png``."""
    if isinstance(depth, np.ndarray):
        if depth.ndim != 2:
            raise ValueError(f"depth array must be 2-D (H, W), got shape {depth.shape}")
        if depth.dtype == np.uint16:
            return "depth.png", _png(np.ascontiguousarray(depth)), "image/png"
        if depth.dtype in (np.float32, np.float64):
            buf = io.BytesIO()
            np.save(buf, np.ascontiguousarray(depth, dtype=np.float32), allow_pickle=False)
            return "depth.npy", buf.getvalue(), _NPY_MIME
        raise ValueError(
            f"depth array must be uint16 (units) or float32 (metres), got {depth.dtype}"
        )
    data = _read_bytes(depth)
    name, mime = _sniff_mime(data)
    return ("depth.npy" if name == "depth.npy" else "depth.png"), data, mime


def camera_json(camera: Mapping[str, Any] | Any) -> dict[str, float]:
    """Intrinsics as the API's camera object, from a dict or any object with fx, fy, cx, cy
    (pixels) and optionally depth_scale_mm / depth_scale (mm per depth-PNG unit)."""
    if isinstance(camera, Mapping):
        return {k: v for k, v in camera.items() if v is not None}
    out: dict[str, float] = {}
    for key in ("fx", "fy", "cx", "cy"):
        if not hasattr(camera, key):
            raise TypeError(f"camera object has no attribute {key!r}")
        out[key] = float(getattr(camera, key))
    for key in ("depth_scale_mm", "depth_scale"):
        if getattr(camera, key, None) is not None:
            out["depth_scale"] = float(getattr(camera, key))
            break
    return out


def pose_form_fields(
    camera: Mapping[str, Any] | Any, **options: Unpack[PoseRequestOptions]
) -> dict[str, str]:
    """The non-file fields of a multipart pose request; options left None are not sent."""
    fields = {"camera": json.dumps(camera_json(camera))}
    for name, value in options.items():
        if name not in _FORM_FIELD:
            raise TypeError(f"unknown pose request option {name!r}")
        if value is not None:
            fields[name] = _FORM_FIELD[name](value)
    return fields


def encode_multipart(
    fields: Mapping[str, str], files: Mapping[str, tuple[str, bytes, str]]
) -> tuple[bytes, str]:
    """A ``multipart/form-data`` body and its Content-Type, built once so that it can be re-sent
    many times (the load generator does)."""
    boundary = secrets.token_hex(16)
    parts: list[bytes] = []
    for name, value in fields.items():
        parts.append(
            f'--{boundary}\r\nContent-Disposition: form-data; name="{name}"\r\n\r\n'.encode()
            + value.encode()
            + b"\r\n"
        )
    for name, (filename, data, mime) in files.items():
        head = (
            f'--{boundary}\r\nContent-Disposition: form-data; name="{name}"; '
            f'filename="{filename}"\r\nContent-Type: {mime}\r\n\r\n'
        )
        parts.append(head.encode() + data + b"\r\n")
    parts.append(f"--{boundary}--\r\n".encode())
    return b"".join(parts), f"multipart/form-data; boundary={boundary}"


def encode_pose_request(
    rgb: ImageInput,
    depth: ImageInput | None = None,
    *,
    camera: Mapping[str, Any] | Any,
    **options: Unpack[PoseRequestOptions],
) -> tuple[bytes, str]:
    """(body, content type) of a ``/v1/pose`` request."""
    files = {"rgb": encode_rgb(rgb)}
    if depth is not None:
        files["depth"] = encode_depth(depth)
    return encode_multipart(pose_form_fields(camera, **options), files)
