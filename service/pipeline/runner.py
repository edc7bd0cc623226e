"""One request through one pipeline: preprocess -> detect -> crop -> pose -> solve -> refine."""

from __future__ import annotations

import asyncio
import logging
import math
import time
from contextlib import nullcontext
from dataclasses import dataclass, field

import numpy as np

from service.batching.worker import BatchWorker, ItemTiming
from service.errors import DeadlineExceeded, DepthError, GeometryError, InputError
from service.geometry.backproject import (
    backproject_depth,
    backproject_depth_with_pixels,
    sample_indices,
)
from service.geometry.pose_record import pose_numbers
from service.geometry.transforms import box_keypoints_mm
from service.kinds.registry import pose_kind
from service.kinds.solve import CropContext, Solution
from service.pipeline.detector import Detections
from service.pipeline.models import DetectorJob, PoseJob
from service.pipeline.preprocess import (
    Normalisation,
    crop_and_resize,
    crop_window,
    letterbox_image,
)
from service.pipeline.refine import refine_with_depth
from service.poses import Pose, SolverInfo
from service.store.loader import LoadedModel
from service.store.manifest import ModelManifest, PipelineManifest
from service.store.objects import ObjectSet, with_model_keypoints

log = logging.getLogger("sextant.pipeline")

MIN_DEPTH_POINTS = 10


@dataclass(frozen=True)
class GivenBox:
    """A detection given with the request: image pixels, and the object id it shows."""

    box_xyxy: tuple[float, float, float, float]
    object_id: int


# the detector's timing of a request that gave its own boxes: no call
NO_DETECTOR_CALL = ItemTiming(batch_size=0, queue_wait_ms=0.0, compute_ms=0.0)


def given_detections(boxes: tuple[GivenBox, ...]) -> tuple[Detections, list[int]]:
    """The caller's boxes as detections of score 1 (class index i = box i), and their ids."""
    xyxy = np.array([b.box_xyxy for b in boxes], dtype=np.float64).reshape(-1, 4)
    n = len(boxes)
    return Detections(xyxy, np.ones(n), np.arange(n, dtype=np.int64)), [b.object_id for b in boxes]


@dataclass(frozen=True)
class PoseQuery:
    """A decoded request: image, intrinsics, options, and its deadline (``time.monotonic``)."""

    rgb: np.ndarray  # (H, W, 3) uint8 RGB
    K: np.ndarray  # (3, 3)
    deadline: float
    depth_mm: np.ndarray | None = None  # (H, W) float32 millimetres, 0 = invalid
    objects: frozenset[int] | None = None
    min_confidence: float = 0.0
    max_detections: int = 50
    refine: str = "none"
    boxes: tuple[GivenBox, ...] | None = None  # the caller's detections: the detector is skipped
    size_m: float | None = None  # category-level objects: size along the scale axis, metres


PoseEstimate = Pose  # one estimated pose (service.poses)


def check_deadline(deadline: float, stage: str) -> None:
    """``DeadlineExceeded`` when ``deadline`` (``time.monotonic``) has passed before ``stage``."""
    if time.monotonic() > deadline:
        raise DeadlineExceeded(f"the request's deadline passed before {stage}")


def _finite_scalars(confidence: float, sol: Solution) -> bool:
    """The pose's scalars are finite (its arrays: :func:`pose_numbers`' flag); extreme inputs can
    make a solver emit NaN."""
    scalars = (confidence, sol.reprojection_error_px, *(sol.size_m or ()))
    return all(v is None or math.isfinite(v) for v in scalars)


@dataclass
class PipelineResult:
    poses: list[PoseEstimate]
    timings_ms: dict[str, float] = field(default_factory=dict)
    batch_detector: int = 0
    batch_pose: list[int] = field(default_factory=list)
    crops: int = 0  # detections cropped and sent to the pose model


def _normalisation(m: ModelManifest) -> Normalisation:
    p = m.preprocess
    return Normalisation(channel_order=p.channel_order, scale=p.scale, mean=p.mean, std=p.std)


@dataclass(frozen=True)
class _Crop:
    ctx: CropContext
    job: PoseJob
    object_id: int
    box: tuple[float, float, float, float]
    score: float


class PosePipeline:
    """A detector, a pose model and an object set, served through their batching workers."""

    def __init__(
        self,
        manifest: PipelineManifest,
        detector: LoadedModel,
        pose_model: LoadedModel,
        objects: ObjectSet,
        detector_worker: BatchWorker[DetectorJob, Detections],
        pose_worker: BatchWorker[PoseJob, dict[str, np.ndarray]],
    ) -> None:
        self.manifest = manifest
        self.detector = detector
        self.pose_model = pose_model
        self.objects = objects
        # the objects with the pose model's own keypoints where its manifest gives them
        self._pose_objects = with_model_keypoints(objects.objects, pose_model.manifest.keypoints_mm)
        self.detector_worker = detector_worker
        self.pose_worker = pose_worker
        self.kind = pose_model.manifest.kind
        kind = pose_kind(self.kind)
        self.needs_depth = kind.needs_depth(manifest.solver)
        # the model's optional input: each depth point's pixel in the crop
        self.needs_points_uv = pose_model.manifest.input("points_uv") is not None
        self._solve = kind.solve
        self._det_norm = _normalisation(detector.manifest)
        self._pose_norm = _normalisation(pose_model.manifest)
        cap = manifest.max_instances_per_object
        self.max_instances: dict[int, int | None] = {
            o.id: cap if cap is not None else o.max_instances for o in objects.objects.values()
        }

    @property
    def name(self) -> str:
        return self.manifest.name

    # -- stage 1: the detector -------------------------------------------------------------
    def detector_job(self, rgb: np.ndarray) -> DetectorJob:
        input_hw = self.detector.manifest.preprocess.input_size
        boxed, lb = letterbox_image(rgb, input_hw)
        return DetectorJob(self._det_norm.to_chw(boxed), lb, (rgb.shape[0], rgb.shape[1]))

    # -- stage 2: crops for the pose model ---------------------------------------------------
    def crops(
        self, q: PoseQuery, det: Detections, object_ids: list[int] | None = None
    ) -> list[_Crop]:
        """Crops of the detections, best-scored first; ``object_ids`` gives each detection's
        object (the caller's boxes: they are not capped by ``max_instances``), else the
        detector's class index does."""
        pm = self.pose_model.manifest
        pre = pm.preprocess
        size = pre.input_size[0]
        det_classes = self.detector.manifest.classes
        crops: list[_Crop] = []
        taken: dict[int, int] = {}  # crops per object: the best-scored up to its max_instances
        for i in np.argsort(-det.scores, kind="stable"):
            if len(crops) >= q.max_detections:
                break
            check_deadline(q.deadline, "cropping the detections")
            given = object_ids is not None
            oid = object_ids[i] if object_ids is not None else det_classes[int(det.class_idx[i])]
            if (q.objects is not None and oid not in q.objects) or oid not in pm.classes:
                continue
            cap = self.max_instances.get(oid)
            if cap is not None and not given and taken.get(oid, 0) >= cap:
                continue
            score = float(det.scores[i])
            if score < q.min_confidence:
                continue
            box = tuple(float(v) for v in det.boxes_xyxy[i])
            window = crop_window(box, pre.crop_padding)
            image = self._pose_norm.to_chw(crop_and_resize(q.rgb, window, size))
            pts_centred = centroid = points_uv = None
            if q.depth_mm is not None and self.needs_depth:
                pts_m, uv_px = self._box_depth(q.depth_mm, q.K, box)
                if len(pts_m) < MIN_DEPTH_POINTS:
                    log.debug("detection of object %d has %d depth points", oid, len(pts_m))
                    continue
                if pre.num_points > 0:
                    idx = sample_indices(len(pts_m), pre.num_points, seed=0)
                    sampled = pts_m[idx].astype(np.float64)  # sample_points(pts_m, n, seed=0)
                    centroid = sampled.mean(axis=0)
                    pts_centred = (sampled - centroid).astype(np.float32)
                    if uv_px is not None:
                        points_uv = window.to_input_px(uv_px[idx], size).astype(np.float32)
            ctx = CropContext(
                window=window,
                obj=self._pose_objects[oid],
                K=q.K,
                solver=self.manifest.solver,
                input_size=size,
                depth_mm=q.depth_mm,
                pts_centred_m=pts_centred,
                centroid_m=centroid,
                size_m=q.size_m,
            )
            row = pm.classes.index(oid)
            job = PoseJob(image=image, points=pts_centred, class_row=row, points_uv=points_uv)
            crops.append(_Crop(ctx, job, oid, box, score))  # type: ignore[arg-type]
            taken[oid] = taken.get(oid, 0) + 1
        return crops

    def _box_depth(
        self, depth_mm: np.ndarray, K: np.ndarray, box: tuple[float, ...]
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """Camera-frame points (metres) of the valid depth in the box, and the (column, row)
        pixel of each when the pose model takes ``points_uv`` (else None: not computed)."""
        if self.needs_points_uv:
            return backproject_depth_with_pixels(depth_mm, K, 1.0, box_xyxy=np.asarray(box))
        return backproject_depth(depth_mm, K, 1.0, box_xyxy=np.asarray(box)), None

    # -- stage 3: geometry --------------------------------------------------------------------
    def solve_all(
        self, crops: list[_Crop], outputs: list[dict[str, np.ndarray]], q: PoseQuery
    ) -> tuple[list[PoseEstimate], float, float]:
        poses: list[PoseEstimate] = []
        solve_s = refine_s = 0.0
        for crop, out in zip(crops, outputs, strict=True):
            check_deadline(q.deadline, "solving the poses")
            t0 = time.perf_counter()
            try:
                sol = self._solve(out, crop.ctx)
            except GeometryError as exc:
                log.debug("no pose for object %d: %s", crop.object_id, exc)
                solve_s += time.perf_counter() - t0
                continue
            solve_s += time.perf_counter() - t0
            refined = False
            R, t_mm, rmse = sol.R_cam_from_obj, sol.t_cam_from_obj_mm, sol.fit_rmse_mm
            obj = crop.ctx.obj
            if q.refine == "icp" and q.depth_mm is not None and obj.pts_obj_mm is not None:
                t1 = time.perf_counter()
                try:
                    ref = refine_with_depth(
                        obj.pts_obj_mm,
                        q.depth_mm,
                        crop.box,
                        R,
                        t_mm,
                        q.K,
                        max_distance_mm=self.manifest.solver.icp_max_distance_mm,
                        iterations=self.manifest.solver.icp_iterations,
                        normals_obj=obj.normals_obj,
                    )
                    R, t_mm, rmse, refined = (
                        ref.R_cam_from_obj,
                        ref.t_cam_from_obj_mm,
                        ref.fit_rmse_mm,
                        True,
                    )
                except GeometryError as exc:
                    log.debug("ICP skipped for object %d: %s", crop.object_id, exc)
                refine_s += time.perf_counter() - t1
            confidence = crop.score * sol.confidence
            if confidence < q.min_confidence:
                continue
            t2 = time.perf_counter()  # the pose record is part of the solve stage's time
            pose, finite = self._estimate(crop, sol, R, t_mm, rmse, refined, confidence, q.K)
            solve_s += time.perf_counter() - t2
            if not finite:  # part of the box behind the camera, or a solver's NaN
                log.debug("dropped a non-finite pose of object %d", crop.object_id)
                continue
            poses.append(pose)
        return poses, solve_s * 1000.0, refine_s * 1000.0

    def _estimate(
        self,
        crop: _Crop,
        sol: Solution,
        R: np.ndarray,
        t_mm: np.ndarray,
        rmse: float | None,
        refined: bool,
        confidence: float,
        K: np.ndarray,
    ) -> tuple[PoseEstimate, bool]:
        """The pose record, and whether every number in it is finite (part of the box behind the
        camera, or a solver's NaN, makes it not)."""
        obj = crop.ctx.obj
        box = obj.cuboid_mm if sol.box_mm is None else box_keypoints_mm(sol.box_mm)
        t_mm = np.asarray(t_mm, dtype=np.float64)
        # a solver's pose and the request's checked camera: no need to check them again
        quat, cuboid, finite = pose_numbers(box, R, t_mm, K)
        pose = PoseEstimate(
            object_id=obj.id,
            object_name=obj.name,
            confidence=float(confidence),
            detection_score=crop.score,
            bbox_xyxy=crop.box,
            R_cam_from_obj=R,
            t_cam_from_obj_m=t_mm / 1000.0,
            quaternion_xyzw=quat,
            cuboid_px=cuboid,
            size_m=sol.size_m,
            solver=SolverInfo(
                method=sol.method + ("+icp" if refined else ""),
                inliers=sol.inliers,
                reprojection_error_px=sol.reprojection_error_px,
                fit_rmse_mm=rmse if rmse is not None and np.isfinite(rmse) else None,
                refined=refined,
            ),
        )
        return pose, finite and _finite_scalars(pose.confidence, sol)

    # -- the whole request ------------------------------------------------------------------
    async def estimate(self, q: PoseQuery) -> PipelineResult:
        if self.needs_depth and q.depth_mm is None:
            raise DepthError(
                f"pipeline {self.name!r} ({self.kind}) needs a depth image", field="depth"
            )
        if q.refine == "icp" and q.depth_mm is None:
            raise DepthError("refine=icp needs a depth image", field="depth")
        if q.refine not in ("none", "icp"):
            raise InputError(f"refine must be 'none' or 'icp', got {q.refine!r}", field="refine")
        check_deadline(q.deadline, "the detector")
        # announce this request to both stages so their batches wait for it, and only for it;
        # with the caller's boxes the detector is skipped
        det_announce = nullcontext() if q.boxes is not None else self.detector_worker.incoming()
        with det_announce as det_in, self.pose_worker.incoming() as pose_in:
            object_ids = None
            if q.boxes is None:
                t_pre = time.perf_counter()
                job = await asyncio.to_thread(self.detector_job, q.rgb)
                pre_ms = (time.perf_counter() - t_pre) * 1000.0
                det, det_t = await self.detector_worker.submit(
                    job, deadline=q.deadline, incoming=det_in
                )
            else:
                (det, object_ids), det_t, pre_ms = given_detections(q.boxes), NO_DETECTOR_CALL, 0.0
            t_crop = time.perf_counter()
            crops = await asyncio.to_thread(self.crops, q, det, object_ids)
            crop_ms = (time.perf_counter() - t_crop) * 1000.0
            pose_results: list[
                tuple[dict[str, np.ndarray], ItemTiming]
            ] = await self.pose_worker.submit_many(
                [c.job for c in crops], deadline=q.deadline, incoming=pose_in
            )
        outputs = [r for r, _ in pose_results]
        poses, solve_ms, refine_ms = await asyncio.to_thread(self.solve_all, crops, outputs, q)
        pose_timings = [t for _, t in pose_results]
        calls: dict[int, ItemTiming] = {}
        for t in pose_timings:
            calls.setdefault(t.batch_id, t)
        return PipelineResult(
            poses=poses,
            timings_ms={
                "preprocess": pre_ms + crop_ms,
                "queue_wait": det_t.queue_wait_ms
                + max((t.queue_wait_ms for t in pose_timings), default=0.0),
                "detect": det_t.compute_ms,
                "pose": sum(t.compute_ms for t in calls.values()),
                "solve": solve_ms,
                "refine": refine_ms,
            },
            batch_detector=det_t.batch_size,
            batch_pose=[t.batch_size for t in calls.values()],
            crops=len(crops),
        )
