"""Python client of the Sextant HTTP API: ``SextantClient`` (sync), ``AsyncSextantClient``.

    with SextantClient("http://127.0.0.1:8080") as client:
        result = client.estimate("scene.jpg", camera={"fx": 572.4, "fy": 573.6, "cx": 325.3,
                                                       "cy": 242.0})
        for pose in result.poses:
            print(pose.object_name, pose.R_cam_from_obj, pose.t_cam_from_obj_m)

Images go as ``multipart/form-data``: bytes are sent as they are, paths are read, numpy arrays are
encoded here (uint8 (H, W, 3) RGB -> PNG; uint16 (H, W) depth in sensor units -> 16-bit PNG;
float32/float64 (H, W) depth in metres -> ``.npy``). Errors come back as ``SextantHTTPError``
carrying the RFC 9457 problem document. Network access goes through an httpx transport, so tests
pass ``httpx.ASGITransport(app)`` or ``httpx.MockTransport(handler)``.
"""

from __future__ import annotations

import io
import json
import secrets
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType, TracebackType
from typing import Any, Self

import httpx
import numpy as np

ImageInput = bytes | bytearray | memoryview | str | Path | np.ndarray

_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_NPY_MAGIC = b"\x93NUMPY"


# -- results -------------------------------------------------------------------------------------
def _frozen_array(values: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{what}: expected shape {shape}, got {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class SolverInfo:
    method: str
    inliers: int
    reprojection_error_px: float | None
    fit_rmse_mm: float | None
    refined: bool


@dataclass(frozen=True)
class Pose:
    """One object's pose: ``x_cam = R_cam_from_obj @ x_obj + t_cam_from_obj_m`` (metres).

    R_cam_from_obj: (3, 3) float64, read-only; t_cam_from_obj_m: (3,) float64 metres, camera
    frame (OpenCV: x right, y down, z forward); quaternion_xyzw: (4,); cuboid_px: (9, 2) pixels,
    the 8 projected box corners then the centre; bbox_xyxy: detector box in pixels.
    """

    object_id: int
    object_name: str
    confidence: float
    detection_score: float
    bbox_xyxy: tuple[float, float, float, float]
    R_cam_from_obj: np.ndarray
    t_cam_from_obj_m: np.ndarray
    quaternion_xyzw: np.ndarray
    cuboid_px: np.ndarray
    size_m: tuple[float, float, float] | None
    solver: SolverInfo

    @property
    def T_cam_from_obj(self) -> np.ndarray:
        """(4, 4) float64 homogeneous transform, translation in metres."""
        T = np.eye(4)
        T[:3, :3] = self.R_cam_from_obj
        T[:3, 3] = self.t_cam_from_obj_m
        return T


@dataclass(frozen=True)
class Timings:
    """Server-side time per stage of one request, milliseconds."""

    fetch: float
    decode: float
    queue_wait: float
    detect: float
    pose: float
    solve: float
    refine: float
    total: float


@dataclass(frozen=True)
class BatchSizes:
    """Sizes of the model calls that served a request: one detector call, one or more pose calls."""

    detector: int
    pose: tuple[int, ...]


@dataclass(frozen=True)
class PipelineInfo:
    name: str
    version: str
    detector: str
    pose_model: str
    kind: str


@dataclass(frozen=True)
class PoseResult:
    """A parsed ``/v1/pose`` response; ``raw`` is the JSON as received (read-only mapping)."""

    request_id: str
    pipeline: PipelineInfo
    image_width: int
    image_height: int
    poses: tuple[Pose, ...]
    timings_ms: Timings
    batch: BatchSizes
    raw: Mapping[str, Any]


def _pose(p: Mapping[str, Any]) -> Pose:
    s = p["solver"]
    size = p.get("size_m")
    return Pose(
        object_id=int(p["object_id"]),
        object_name=str(p["object_name"]),
        confidence=float(p["confidence"]),
        detection_score=float(p["detection_score"]),
        bbox_xyxy=tuple(float(v) for v in p["bbox_xyxy"]),  # type: ignore[arg-type]
        R_cam_from_obj=_frozen_array(p["rotation"], (3, 3), "rotation"),
        t_cam_from_obj_m=_frozen_array(p["translation_m"], (3,), "translation_m"),
        quaternion_xyzw=_frozen_array(p["quaternion_xyzw"], (4,), "quaternion_xyzw"),
        cuboid_px=_frozen_array(p["cuboid_px"], (9, 2), "cuboid_px"),
        size_m=tuple(float(v) for v in size) if size is not None else None,  # type: ignore[arg-type]
        solver=SolverInfo(
            method=str(s["method"]),
            inliers=int(s["inliers"]),
            reprojection_error_px=s.get("reprojection_error_px"),
            fit_rmse_mm=s.get("fit_rmse_mm"),
            refined=bool(s["refined"]),
        ),
    )


def parse_pose_response(body: Mapping[str, Any]) -> PoseResult:
    """Build a ``PoseResult`` from a decoded ``/v1/pose`` JSON body; ``ValueError`` if malformed."""
    try:
        t = body["timings_ms"]
        return PoseResult(
            request_id=str(body["request_id"]),
            pipeline=PipelineInfo(
                **{k: str(body["pipeline"][k]) for k in PipelineInfo.__annotations__}
            ),
            image_width=int(body["image"]["width"]),
            image_height=int(body["image"]["height"]),
            poses=tuple(_pose(p) for p in body["poses"]),
            timings_ms=Timings(**{k: float(t.get(k, 0.0)) for k in Timings.__annotations__}),
            batch=BatchSizes(
                detector=int(body["batch"]["detector"]),
                pose=tuple(int(b) for b in body["batch"]["pose"]),
            ),
            raw=MappingProxyType(dict(body)),
        )
    except (KeyError, TypeError) as exc:
        raise ValueError(f"not a pose response: {exc!r}") from None


# -- errors --------------------------------------------------------------------------------------
class SextantHTTPError(Exception):
    """A non-2xx answer. ``problem`` is the RFC 9457 body (or a stand-in built from the status)."""

    def __init__(self, status: int, problem: Mapping[str, Any], retry_after_s: float | None):
        self.status = status
        self.problem = dict(problem)
        self.title = str(problem.get("title", ""))
        self.detail = str(problem.get("detail", ""))
        self.field: str | None = problem.get("field")
        self.type: str | None = problem.get("type")
        self.request_id: str | None = problem.get("request_id")
        self.retry_after_s = retry_after_s
        where = f" [{self.field}]" if self.field else ""
        super().__init__(f"{status} {self.title}: {self.detail}{where}")


def _retry_after(response: httpx.Response) -> float | None:
    value = response.headers.get("retry-after")
    if value is None:
        return None
    try:
        return float(value)
    except ValueError:
        return None  # an HTTP date; the service sends seconds


def raise_for_problem(response: httpx.Response) -> None:
    """Raise ``SextantHTTPError`` for a 4xx/5xx response; do nothing otherwise."""
    if response.status_code < 400:
        return
    try:
        body = response.json()
        if not isinstance(body, dict):
            raise ValueError
    except ValueError:
        body = {"title": response.reason_phrase, "detail": response.text[:500]}
    body.setdefault("status", response.status_code)
    raise SextantHTTPError(response.status_code, body, _retry_after(response))


# -- request encoding ----------------------------------------------------------------------------
def _sniff_mime(data: bytes) -> tuple[str, str]:
    if data.startswith(_PNG_MAGIC):
        return "image.png", "image/png"
    if data.startswith(b"\xff\xd8"):
        return "image.jpg", "image/jpeg"
    if data.startswith(_NPY_MAGIC):
        return "depth.npy", "application/octet-stream"
    return "image", "application/octet-stream"


def _png(arr: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", arr)
    if not ok:
        raise ValueError("OpenCV could not encode the array as PNG")
    return buf.tobytes()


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
    """A depth input: bytes, a path, uint16 (H, W) in sensor units, or float (H, W) in metres."""
    if isinstance(depth, np.ndarray):
        if depth.ndim != 2:
            raise ValueError(f"depth array must be 2-D (H, W), got shape {depth.shape}")
        if depth.dtype == np.uint16:
            return "depth.png", _png(np.ascontiguousarray(depth)), "image/png"
        if depth.dtype in (np.float32, np.float64):
            buf = io.BytesIO()
            np.save(buf, np.ascontiguousarray(depth, dtype=np.float32), allow_pickle=False)
            return "depth.npy", buf.getvalue(), "application/octet-stream"
        raise ValueError(
            f"depth array must be uint16 (units) or float32 (metres), got {depth.dtype}"
        )
    data = _read_bytes(depth)
    name, mime = _sniff_mime(data)
    return ("depth.npy" if name == "depth.npy" else "depth.png"), data, mime


def _read_bytes(value: ImageInput) -> bytes:
    if isinstance(value, bytes | bytearray | memoryview):
        return bytes(value)
    if isinstance(value, str | Path):
        return Path(value).read_bytes()
    raise TypeError(f"expected bytes, a path or a numpy array, got {type(value).__name__}")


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
    camera: Mapping[str, Any] | Any,
    *,
    pipeline: str | None = None,
    objects: Sequence[int | str] | str | None = None,
    min_confidence: float | None = None,
    refine: bool | str | None = None,
    timeout_ms: int | None = None,
) -> dict[str, str]:
    """The non-file fields of a multipart pose request."""
    fields = {"camera": json.dumps(camera_json(camera))}
    if pipeline is not None:
        fields["pipeline"] = pipeline
    if objects is not None:
        fields["objects"] = objects if isinstance(objects, str) else ",".join(map(str, objects))
    if min_confidence is not None:
        fields["min_confidence"] = repr(float(min_confidence))
    if refine is not None:
        fields["refine"] = ("icp" if refine else "none") if isinstance(refine, bool) else refine
    if timeout_ms is not None:
        fields["timeout_ms"] = str(int(timeout_ms))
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
    **options: Any,
) -> tuple[bytes, str]:
    """(body, content type) of a ``/v1/pose`` request; ``options`` as ``pose_form_fields``."""
    files = {"rgb": encode_rgb(rgb)}
    if depth is not None:
        files["depth"] = encode_depth(depth)
    return encode_multipart(pose_form_fields(camera, **options), files)


def _headers(api_key: str | None) -> dict[str, str]:
    return {"Authorization": f"Bearer {api_key}"} if api_key else {}


def _ready(response: httpx.Response) -> bool:
    if response.status_code == 503:
        return False
    raise_for_problem(response)
    return True


# -- clients -------------------------------------------------------------------------------------
class SextantClient:
    """Blocking client; one connection pool, closed by ``close()`` or the ``with`` block."""

    def __init__(
        self,
        base_url: str,
        *,
        api_key: str | None = None,
        timeout_s: float = 30.0,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self._http = httpx.Client(
            base_url=base_url, headers=_headers(api_key), timeout=timeout_s, transport=transport
        )

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: type[BaseException] | BaseException | TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _post_pose(
        self, path: str, rgb: ImageInput, depth: ImageInput | None, **kw: Any
    ) -> httpx.Response:
        body, ctype = encode_pose_request(rgb, depth, **kw)
        response = self._http.post(path, content=body, headers={"Content-Type": ctype})
        raise_for_problem(response)
        return response

    def estimate(
        self,
        rgb: ImageInput,
        depth: ImageInput | None = None,
        *,
        camera: Mapping[str, Any] | Any,
        pipeline: str | None = None,
        objects: Sequence[int | str] | str | None = None,
        min_confidence: float | None = None,
        refine: bool | str | None = None,
        timeout_ms: int | None = None,
    ) -> PoseResult:
        """POST /v1/pose; the poses of the objects seen in ``rgb`` (and aligned ``depth``)."""
        response = self._post_pose(
            "/v1/pose", rgb, depth, camera=camera, pipeline=pipeline, objects=objects,
            min_confidence=min_confidence, refine=refine, timeout_ms=timeout_ms,
        )  # fmt: skip
        return parse_pose_response(response.json())

    def render(
        self, rgb: ImageInput, depth: ImageInput | None = None, *, camera: Any, **options: Any
    ) -> bytes:
        """POST /v1/pose/render; a PNG of the image with the poses drawn."""
        return self._post_pose("/v1/pose/render", rgb, depth, camera=camera, **options).content

    def models(self) -> dict[str, Any]:
        """GET /v1/models: the pipelines, their models, batching settings and objects."""
        response = self._http.get("/v1/models")
        raise_for_problem(response)
        return response.json()

    def health(self) -> bool:
        """GET /healthz: True when the process answers."""
        response = self._http.get("/healthz")
        raise_for_problem(response)
        return True

    def ready(self) -> bool:
        """GET /readyz: True once the models are warmed up, False while warming up (503)."""
        return _ready(self._http.get("/readyz"))


class AsyncSextantClient:
    """The same API as ``SextantClient`` with ``await``; use ``async with``."""

    def __init__(
        self,
        base_url: str,
        *,
        api_key: str | None = None,
        timeout_s: float = 30.0,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        self._http = httpx.AsyncClient(
            base_url=base_url, headers=_headers(api_key), timeout=timeout_s, transport=transport
        )

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self, *exc: type[BaseException] | BaseException | TracebackType | None
    ) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def _post_pose(
        self, path: str, rgb: ImageInput, depth: ImageInput | None, **kw: Any
    ) -> httpx.Response:
        body, ctype = encode_pose_request(rgb, depth, **kw)
        response = await self._http.post(path, content=body, headers={"Content-Type": ctype})
        raise_for_problem(response)
        return response

    async def estimate(
        self,
        rgb: ImageInput,
        depth: ImageInput | None = None,
        *,
        camera: Mapping[str, Any] | Any,
        pipeline: str | None = None,
        objects: Sequence[int | str] | str | None = None,
        min_confidence: float | None = None,
        refine: bool | str | None = None,
        timeout_ms: int | None = None,
    ) -> PoseResult:
        """POST /v1/pose; see ``SextantClient.estimate``."""
        response = await self._post_pose(
            "/v1/pose", rgb, depth, camera=camera, pipeline=pipeline, objects=objects,
            min_confidence=min_confidence, refine=refine, timeout_ms=timeout_ms,
        )  # fmt: skip
        return parse_pose_response(response.json())

    async def render(
        self, rgb: ImageInput, depth: ImageInput | None = None, *, camera: Any, **options: Any
    ) -> bytes:
        response = await self._post_pose("/v1/pose/render", rgb, depth, camera=camera, **options)
        return response.content

    async def models(self) -> dict[str, Any]:
        response = await self._http.get("/v1/models")
        raise_for_problem(response)
        return response.json()

    async def health(self) -> bool:
        response = await self._http.get("/healthz")
        raise_for_problem(response)
        return True

    async def ready(self) -> bool:
        return _ready(await self._http.get("/readyz"))


__all__ = [
    "AsyncSextantClient",
    "BatchSizes",
    "PipelineInfo",
    "Pose",
    "PoseResult",
    "SextantClient",
    "SextantHTTPError",
    "SolverInfo",
    "Timings",
    "encode_pose_request",
    "parse_pose_response",
]
