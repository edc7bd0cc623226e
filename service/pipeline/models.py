"""Batch functions of the two model stages: whole images to the detector, crops to the pose model.

These run in the batching workers' inference threads. They take and return plain arrays and
dataclasses; one item's bad output becomes that item's error, not its batch-mates'.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from service.errors import InferenceError, SextantError
from service.pipeline.detector import Detections, decode_end2end, decode_yolov8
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


def _item_error(exc: Exception) -> Exception:
    return exc if isinstance(exc, SextantError) else InferenceError(str(exc))


class DetectorBatch:
    """``run_batch`` for a detector model."""

    def __init__(self, model: LoadedModel) -> None:
        self.model = model
        m = model.manifest
        self.input_name = m.inputs[0].name
        self.num_classes = len(m.classes)
        self.post = m.postprocess

    def __call__(self, jobs: list[DetectorJob]) -> Sequence[Detections | Exception]:
        x = np.stack([j.tensor for j in jobs]).astype(np.float32, copy=False)
        out = self.model.session.run({self.input_name: x})
        m = self.model.manifest
        results: list[Detections | Exception] = []
        for b, job in enumerate(jobs):
            try:
                if m.kind == "yolov8":
                    raw = next(iter(out.values()))
                    if raw.shape[0] != len(jobs):
                        raise InferenceError(
                            f"detector returned batch {raw.shape[0]} for {len(jobs)} images"
                        )
                    det = decode_yolov8(
                        raw[b],
                        num_classes=self.num_classes,
                        score_threshold=self.post.score_threshold,
                        iou_threshold=self.post.iou_threshold,
                        max_detections=self.post.max_detections,
                    )
                else:
                    det = decode_end2end(
                        out["boxes"][b],
                        out["scores"][b],
                        out["labels"][b],
                        num_classes=self.num_classes,
                        score_threshold=self.post.score_threshold,
                        max_detections=self.post.max_detections,
                    )
                h, w = job.image_hw
                boxes = job.letterbox.to_image_xyxy(det.boxes_xyxy)
                boxes[:, [0, 2]] = np.clip(boxes[:, [0, 2]], 0, w)
                boxes[:, [1, 3]] = np.clip(boxes[:, [1, 3]], 0, h)
                keep = (boxes[:, 2] - boxes[:, 0] >= 1) & (boxes[:, 3] - boxes[:, 1] >= 1)
                results.append(Detections(boxes[keep], det.scores[keep], det.class_idx[keep]))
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
        self.has_points = model.manifest.input("points") is not None

    def __call__(self, jobs: list[PoseJob]) -> Sequence[dict[str, np.ndarray] | Exception]:
        feeds = {"image": np.stack([j.image for j in jobs]).astype(np.float32, copy=False)}
        if self.has_points:
            if any(j.points is None for j in jobs):
                raise InferenceError("a crop without depth points reached an RGB-D model")
            feeds["points"] = np.stack([j.points for j in jobs]).astype(np.float32)  # type: ignore[misc]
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
        return PoseJob(image=np.zeros((3, h, w), np.float32), points=pts, class_row=0)
