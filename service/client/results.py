"""The parsed ``/v1/pose`` response: a tree of frozen dataclasses, arrays read-only."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from types import MappingProxyType
from typing import Any

import numpy as np

from service.poses import Pose, SolverInfo


def _frozen_array(values: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{what}: expected shape {shape}, got {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Timings:
    """Server-side time per stage of one request, milliseconds (``decode``: images and camera;
    ``preprocess``: the detector's letterbox and the pose model's crops)."""

    fetch: float
    decode: float
    preprocess: float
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
    """Build a ``PoseResult`` from a decoded ``/v1/pose`` JSON body; ``ValueError`` if malformed.

    A stage missing from ``timings_ms`` (an older server) reads as 0.
    """
    try:
        t = body["timings_ms"]
        return PoseResult(
            request_id=str(body["request_id"]),
            pipeline=PipelineInfo(
                **{f.name: str(body["pipeline"][f.name]) for f in fields(PipelineInfo)}
            ),
            image_width=int(body["image"]["width"]),
            image_height=int(body["image"]["height"]),
            poses=tuple(_pose(p) for p in body["poses"]),
            timings_ms=Timings(**{f.name: float(t.get(f.name, 0.0)) for f in fields(Timings)}),
            batch=BatchSizes(
                detector=int(body["batch"]["detector"]),
                pose=tuple(int(b) for b in body["batch"]["pose"]),
            ),
            raw=MappingProxyType(dict(body)),
        )
    except (KeyError, TypeError) as exc:
        raise ValueError(f"not a pose response: {exc!r}") from None
