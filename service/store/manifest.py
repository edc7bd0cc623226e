"""Pydantic models of the store's manifests (docs/model-contracts.md) and their loader."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Literal, TypeVar

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from service.errors import ManifestError


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class TensorSpec(_Strict):
    name: str
    shape: list[int]
    dtype: Literal["float32", "float16", "int64", "int32", "uint8"]

    @field_validator("shape")
    @classmethod
    def _batch_axis_dynamic(cls, shape: list[int]) -> list[int]:
        if not shape or shape[0] != -1:
            raise ValueError("axis 0 is the batch axis and must be -1 (dynamic)")
        if any(d == 0 or d < -1 for d in shape):
            raise ValueError("dimensions are positive or -1")
        return shape


class Preprocess(_Strict):
    input_size: tuple[int, int]
    channel_order: Literal["rgb", "bgr"] = "rgb"
    scale: float = 1.0 / 255.0
    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    std: tuple[float, float, float] = (1.0, 1.0, 1.0)
    crop_padding: float = Field(default=1.2, gt=0)
    num_points: int = Field(default=0, ge=0)

    @field_validator("input_size")
    @classmethod
    def _positive(cls, v: tuple[int, int]) -> tuple[int, int]:
        if v[0] < 8 or v[1] < 8:
            raise ValueError("input_size must be at least 8x8")
        return v

    @field_validator("std")
    @classmethod
    def _nonzero(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        if any(s == 0 for s in v):
            raise ValueError("std must be non-zero")
        return v


class Batching(_Strict):
    max_batch_size: int = Field(default=16, ge=1, le=1024)
    max_delay_ms: float = Field(default=2.0, ge=0, le=1000)
    queue_size: int = Field(default=256, ge=1)
    # batches run at once, each in its own thread (onnxruntime sessions take concurrent calls);
    # None: the settings' batching.concurrency, else 2
    concurrency: int | None = Field(default=None, ge=1, le=64)


class Postprocess(_Strict):
    score_threshold: float = Field(default=0.25, ge=0, le=1)
    iou_threshold: float = Field(default=0.5, ge=0, le=1)
    max_detections: int = Field(default=100, ge=1)


class ModelManifest(_Strict):
    name: str
    role: Literal["detector", "pose"]
    kind: str  # a name of service.kinds.registry.KINDS, checked by service.store.contracts
    version: int | None = Field(default=None, ge=1)
    description: str = ""
    inputs: list[TensorSpec]
    outputs: list[TensorSpec]
    preprocess: Preprocess
    classes: list[int] = Field(min_length=1)
    batching: Batching = Field(default_factory=Batching)
    postprocess: Postprocess = Field(default_factory=Postprocess)
    # a keypoint model's own keypoints per object id (object frame, mm), where it was trained
    # to other points than the object set's (PVNet's surface keypoints); every class then
    keypoints_mm: dict[int, list[tuple[float, float, float]]] | None = None

    @model_validator(mode="after")
    def _keypoints_cover_the_classes(self) -> ModelManifest:
        if self.keypoints_mm is not None:
            if set(self.keypoints_mm) != set(self.classes):
                raise ValueError(
                    f"keypoints_mm has objects {sorted(self.keypoints_mm)}, "
                    f"the classes are {sorted(self.classes)}"
                )
            counts = {len(v) for v in self.keypoints_mm.values()}
            if len(counts) != 1 or min(counts) < 3:
                raise ValueError("keypoints_mm needs the same number (>= 3) for every object")
        return self

    def input(self, name: str) -> TensorSpec | None:
        return next((t for t in self.inputs if t.name == name), None)

    def output(self, name: str) -> TensorSpec | None:
        return next((t for t in self.outputs if t.name == name), None)


class SolverSettings(_Strict):
    pnp_reprojection_px: float = Field(default=8.0, gt=0)
    ransac_iterations: int = Field(default=100, ge=1)
    kabsch_inlier_mm: float = Field(default=20.0, gt=0)
    voting_hypotheses: int = Field(default=128, ge=8)
    voting_cosine: float = Field(default=0.99, gt=0, lt=1)
    densepose_mode: Literal["best", "average"] = "best"
    icp_max_distance_mm: float = Field(default=20.0, gt=0)
    icp_iterations: int = Field(default=30, ge=1)
    min_mask_pixels: int = Field(default=20, ge=3)
    nocs_inlier_m: float = Field(default=0.02, gt=0)
    # nocs: "umeyama" fits the coordinates onto the depth points (needs depth); "pnp" maps them
    # to object points through the object's box and solves PnP-RANSAC on their pixels (RGB
    # only; depth is not used); "auto": umeyama when the request has depth, else pnp
    nocs_solver: Literal["auto", "umeyama", "pnp"] = "umeyama"
    # keypoints2d: a crop whose mean keypoint confidence is below this gives no pose (Objectron:
    # its presence score, which MediaPipe thresholds at 0.1)
    min_keypoint_confidence: float = Field(default=0.0, ge=0, le=1)


class PipelineManifest(_Strict):
    name: str
    version: str = "1"
    default: bool = False
    description: str = ""
    detector: str
    pose_model: str
    object_set: str
    # where the models come from and under which licence, for people (GET /v1/models)
    source: str = ""
    licence: str = ""
    # detections kept per object and image: an integer, or null for the object set's
    # ``max_instances`` of each object (unlimited where it gives none)
    max_instances_per_object: int | None = Field(default=None, ge=1)
    # the refinement a request gets when it does not name one (``refine`` unset) and has depth
    refine: Literal["none", "icp"] = "none"
    solver: SolverSettings = Field(default_factory=SolverSettings)


class ContinuousSymmetry(_Strict):
    axis: tuple[float, float, float]
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


class CategoryLevel(_Strict):
    """Marks an object as a category (any cup): ``box_mm`` is a typical box, centred on the
    origin; the solver estimates the proportions from the image and the scale from depth, the
    request's ``size_m`` (the side along ``scale_axis``) or else ``box_mm``'s side along it."""

    scale_axis: Literal["x", "y", "z"] = "y"


class ObjectEntry(_Strict):
    id: int
    name: str
    diameter_mm: float = Field(gt=0)
    box_mm: dict[str, float]
    keypoints_mm: list[tuple[float, float, float]] = Field(min_length=3)
    symmetries_discrete: list[list[float]] = Field(default_factory=list)
    symmetries_continuous: list[ContinuousSymmetry] = Field(default_factory=list)
    points: str | None = None
    # at most this many instances in one image (LM-O: 1); the pipeline keeps the best-scored
    max_instances: int | None = Field(default=None, ge=1)
    category_level: CategoryLevel | None = None

    @field_validator("box_mm")
    @classmethod
    def _box_fields(cls, box: dict[str, float]) -> dict[str, float]:
        need = ("min_x", "min_y", "min_z", "size_x", "size_y", "size_z")
        missing = [k for k in need if k not in box]
        if missing:
            raise ValueError(f"missing {', '.join(missing)}")
        return box

    @model_validator(mode="after")
    def _category_box_centred(self) -> ObjectEntry:
        if self.category_level is not None:
            for a in "xyz":
                size, lo = self.box_mm[f"size_{a}"], self.box_mm[f"min_{a}"]
                if size <= 0 or abs(lo + size / 2) > 1e-6 * size:
                    raise ValueError(
                        "a category-level object's box_mm is centred on the origin "
                        f"(min_{a} = -size_{a} / 2) with positive sides"
                    )
        return self

    @field_validator("symmetries_discrete")
    @classmethod
    def _sym16(cls, syms: list[list[float]]) -> list[list[float]]:
        if any(len(s) != 16 for s in syms):
            raise ValueError("each discrete symmetry is a 4x4 row-major matrix (16 numbers)")
        return syms


class ObjectSetManifest(_Strict):
    name: str
    objects: list[ObjectEntry] = Field(min_length=1)


M = TypeVar("M", bound=BaseModel)


def read_manifest(path: Path, model: type[M]) -> M:
    """Parse a JSON manifest; errors name the file and the field."""
    try:
        raw: Any = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ManifestError("file not found", path=str(path)) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ManifestError(f"not valid JSON ({exc})", path=str(path)) from None
    try:
        return model.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        field = ".".join(str(p) for p in err["loc"]) or "(root)"
        raise ManifestError(err["msg"], path=str(path), field=field) from None
