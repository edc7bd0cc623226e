"""Pydantic models of the API's bodies; their JSON Schemas are the committed openapi.yaml."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from service.pipeline.query import PoseOptions

Matrix3 = list[list[float]]


class CameraIn(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)  # numbers as numbers, as in the form
    fx: float = Field(description="focal length x, pixels")
    fy: float = Field(description="focal length y, pixels")
    cx: float = Field(description="principal point x, pixels")
    cy: float = Field(description="principal point y, pixels")
    depth_scale: float | None = Field(
        default=None, description="millimetres per unit of a 16-bit depth PNG (BOP); default 1"
    )
    width: int | None = None
    height: int | None = None


class PoseRequestJSON(PoseOptions):
    """``application/json`` form: images by URL or base64, exactly one source each."""

    rgb_url: str | None = None
    rgb_base64: str | None = None
    depth_url: str | None = None
    depth_base64: str | None = None
    camera: CameraIn


class PipelineRef(BaseModel):
    name: str
    version: str
    detector: str
    pose_model: str
    kind: str


class ImageInfo(BaseModel):
    width: int
    height: int


class SolverOut(BaseModel):
    method: str
    inliers: int
    reprojection_error_px: float | None = None
    fit_rmse_mm: float | None = None
    refined: bool


class PoseOut(BaseModel):
    object_id: int
    object_name: str
    confidence: float = Field(ge=0.0, le=1.0)
    detection_score: float = Field(description="the detector's score; 1 for a box of the request")
    bbox_xyxy: list[float] = Field(min_length=4, max_length=4, description="pixels")
    rotation: Matrix3 = Field(description="3x3 row-major, camera-from-object")
    translation_m: list[float] = Field(min_length=3, max_length=3, description="camera frame, m")
    quaternion_xyzw: list[float] = Field(min_length=4, max_length=4)
    cuboid_px: list[list[float]] = Field(description="8 projected box corners then the centre, px")
    size_m: list[float] | None = Field(
        default=None, description="category-level kinds: box size, m"
    )
    solver: SolverOut


class Timings(BaseModel):
    """Server-side time per stage of one request, milliseconds."""

    fetch: float = 0.0
    decode: float = Field(default=0.0, description="images to arrays, camera checks")
    preprocess: float = Field(default=0.0, description="detector letterbox, pose-model crops")
    queue_wait: float = 0.0
    detect: float = 0.0
    pose: float = 0.0
    solve: float = 0.0
    refine: float = 0.0
    total: float = 0.0


class BatchOut(BaseModel):
    detector: int = Field(description="size of the detector call that served this request")
    pose: list[int] = Field(description="sizes of the pose-model calls that served its crops")


class PoseResponse(BaseModel):
    request_id: str
    pipeline: PipelineRef
    image: ImageInfo
    poses: list[PoseOut]
    timings_ms: Timings
    batch: BatchOut


class TensorOut(BaseModel):
    name: str
    shape: list[int]
    dtype: str


class BatchingOut(BaseModel):
    max_batch_size: int
    max_delay_ms: float
    queue_size: int


class ModelOut(BaseModel):
    name: str
    role: str
    kind: str
    version: int
    input_size: list[int]
    inputs: list[TensorOut]
    outputs: list[TensorOut]
    batching: BatchingOut
    execution_provider: str | None = Field(
        default=None,
        description="the onnxruntime execution provider the model runs on "
        "(CPUExecutionProvider, CUDAExecutionProvider or TensorrtExecutionProvider; setting "
        "onnx.execution_provider); null for a session that is not onnxruntime's",
    )


class ObjectOut(BaseModel):
    id: int
    name: str
    diameter_mm: float
    symmetric: bool
    max_instances: int | None = Field(
        default=None, description="poses kept per image for this object (null: no limit)"
    )
    scale_axis: str | None = Field(
        default=None,
        description="category-level objects: the box side (x, y or z) whose length sets the "
        "scale (request size_m); null for an object known exactly",
    )
    default_size_m: float | None = Field(
        default=None,
        description="category-level objects: the size along scale_axis assumed without size_m "
        "or depth, metres",
    )


class PipelineOut(BaseModel):
    name: str
    version: str
    default: bool
    description: str
    kind: str
    needs_depth: bool
    refine: Literal["none", "icp"] = Field(
        default="none",
        description="the refinement a request that sets no `refine` gets when it has depth",
    )
    detector: ModelOut
    pose_model: ModelOut
    object_set: str
    objects: list[ObjectOut]
    source: str = Field(default="", description="where the models come from")
    licence: str = Field(default="", description="the models' licence")


class ModelsResponse(BaseModel):
    default_pipeline: str
    pipelines: list[PipelineOut]


class Health(BaseModel):
    status: str


class Problem(BaseModel):
    """RFC 9457 problem details."""

    type: str
    title: str
    status: int
    detail: str
    instance: str | None = None
    request_id: str | None = None
    field: str | None = None
