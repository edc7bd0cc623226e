"""Batch functions of the two model stages: whole images to the detector, crops to the pose model.

These run in the batching workers' inference threads. They take and return plain arrays and
dataclasses; one item's bad output becomes that item's error, not its batch-mates'.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from service.errors import InferenceError, SextantError
from service.kinds.detect import DecodeParams
from service.kinds.registry import KINDS, detector_kind, pose_kind
from service.pipeline.detector import Detections, in_image
from service.pipeline.preprocess import Letterbox
from service.store.loader import LoadedModel


@dataclass(frozen=True)
class DetectorJob:
    tensor: np.ndarray  # (3, H_in, W_in) float32, normalised
    letterbox: Letterbox
    image_hw: tuple[int, int]


@dataclass(frozen=True)
class PoseJob:
    image: np.ndarray  # (3, S, S) float32, normalised
    points: np.ndarray | None  # (N, 3) float32, metres, centred
    class_row: int  # row of the class axis to keep
    points_uv: np.ndarray | None = None  # (N, 2) float32, each point's pixel in the crop


def _item_error(exc: Exception) -> Exception:
    return exc if isinstance(exc, SextantError) else InferenceError(str(exc))


def _image_outputs(out: dict[str, np.ndarray], b: int, n: int) -> dict[str, np.ndarray]:
    """Image ``b``'s rows of a detector call on ``n`` images."""
    for name, arr in out.items():
        if arr.ndim < 1 or arr.shape[0] != n:
            raise InferenceError(
                f"detector output {name!r} has shape {list(arr.shape)} for {n} images"
            )
    return {name: arr[b] for name, arr in out.items()}


class DetectorBatch:
    """``run_batch`` for a detector model: one call for the images, the kind's decode per image."""

    def __init__(self, model: LoadedModel) -> None:
        self.model = model
        m = model.manifest
        self.input_name = m.inputs[0].name
        self._decode = detector_kind(m.kind).decode
        self._params = DecodeParams(
            num_classes=len(m.classes),
            score_threshold=m.postprocess.score_threshold,
            iou_threshold=m.postprocess.iou_threshold,
            max_detections=m.postprocess.max_detections,
        )

    def __call__(self, jobs: list[DetectorJob]) -> Sequence[Detections | Exception]:
        x = np.stack([j.tensor for j in jobs]).astype(np.float32, copy=False)
        out = self.model.session.run({self.input_name: x})
        results: list[Detections | Exception] = []
        for b, job in enumerate(jobs):
            try:
                det = self._decode(_image_outputs(out, b, len(jobs)), self._params)
                results.append(in_image(det, job.letterbox, job.image_hw))
            except Exception as exc:
                results.append(_item_error(exc))
        return results

    def warmup_job(self) -> DetectorJob:
        spec = self.model.manifest.inputs[0]
        h, w = self.model.manifest.preprocess.input_size
        return DetectorJob(
            tensor=np.zeros((spec.shape[1] if spec.shape[1] > 0 else 3, h, w), np.float32),
            letterbox=Letterbox(1.0, 0.0, 0.0),
            image_hw=(h, w),
        )


class PoseBatch:
    """``run_batch`` for a pose model: stacks crops (and points), splits outputs per crop."""

    def __init__(self, model: LoadedModel) -> None:
        self.model = model
        self.has_points = "points" in pose_kind(model.manifest.kind).contract.inputs
        self.has_points_uv = model.manifest.input("points_uv") is not None  # optional input

    def __call__(self, jobs: list[PoseJob]) -> Sequence[dict[str, np.ndarray] | Exception]:
        feeds = {"image": np.stack([j.image for j in jobs]).astype(np.float32, copy=False)}
        if self.has_points:
            if any(j.points is None for j in jobs):
                raise InferenceError("a crop without depth points reached an RGB-D model")
            feeds["points"] = np.stack([j.points for j in jobs]).astype(np.float32)  # type: ignore[misc]
        if self.has_points_uv:
            uvs = [j.points_uv for j in jobs if j.points_uv is not None]
            if len(uvs) != len(jobs):
                raise InferenceError("a crop without points_uv reached a model that takes them")
            feeds["points_uv"] = np.stack(uvs).astype(np.float32)
        out = self.model.session.run(feeds)
        for name, arr in out.items():
            if arr.ndim < 2 or arr.shape[0] != len(jobs):
                raise InferenceError(
                    f"pose model output {name!r} has shape {list(arr.shape)} for {len(jobs)} crops"
                )
        results: list[dict[str, np.ndarray] | Exception] = []
        for b, job in enumerate(jobs):
            try:
                item = {}
                for name, arr in out.items():
                    row = job.class_row if arr.shape[1] > 1 else 0
                    if row >= arr.shape[1]:
                        raise InferenceError(f"output {name!r} has no class row {row}")
                    item[name] = arr[b, row]
                results.append(item)
            except Exception as exc:
                results.append(_item_error(exc))
        return results

    def warmup_job(self) -> PoseJob:
        pre = self.model.manifest.preprocess
        h, w = pre.input_size
        pts = np.zeros((pre.num_points, 3), np.float32) if self.has_points else None
        uv = np.zeros((pre.num_points, 2), np.float32) if self.has_points_uv else None
        return PoseJob(image=np.zeros((3, h, w), np.float32), points=pts, class_row=0, points_uv=uv)


_BY_ROLE: dict[str, type[DetectorBatch] | type[PoseBatch]] = {
    "detector": DetectorBatch,
    "pose": PoseBatch,
}


def batch_function(model: LoadedModel) -> DetectorBatch | PoseBatch:
    """The ``run_batch`` of a model, chosen by its kind's role."""
    return _BY_ROLE[KINDS[model.manifest.kind].role](model)
