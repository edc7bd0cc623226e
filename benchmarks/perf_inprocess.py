"""Sections (1), (2) and (5) of the performance report, measured in process (no HTTP).

(1) raw onnxruntime throughput of the pipeline's two models at batch 1/8/32; (2) the in-process
pipeline (decode -> detect -> crop -> pose -> solve through ``Runtime`` and
``PosePipeline.estimate``), one frame at a time and N frames concurrently, and every pipeline of
the store one frame at a time with its stages; (5) scaling with objects per image and image
size.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import statistics
import sys
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from service.pipeline.detector import Detections
from service.pipeline.query import BuiltQuery, PoseOptions, build_query
from service.pipeline.runner import PosePipeline, PoseQuery
from service.runtime import Runtime
from service.settings import Settings
from service.store.loader import LoadedModel

BATCHES = (1, 8, 32)
OBJECT_COUNTS = (1, 4, 8)
Frame = tuple[bytes, bytes | None, dict[str, Any]]  # rgb file, depth file or None, camera


# -- (1) raw onnxruntime -----------------------------------------------------------------------
def raw_model_throughput(rt: Runtime, p: PosePipeline, budget_s: float) -> list[dict[str, Any]]:
    rng = np.random.default_rng(0)
    rows = []
    for model in (p.detector, p.pose_model):
        for b in BATCHES:
            feeds = _random_feeds(model, b, rng)
            for _ in range(2):
                model.session.run(feeds)
            times: list[float] = []
            start = time.perf_counter()
            while time.perf_counter() - start < budget_s or len(times) < 3:
                t0 = time.perf_counter()
                model.session.run(feeds)
                times.append(time.perf_counter() - t0)
            med = statistics.median(times)
            rows.append(
                {
                    "model": model.manifest.name,
                    "role": model.manifest.role,
                    "batch": b,
                    "calls": len(times),
                    "ms_per_call": med * 1e3,
                    "items_per_s": b / med,
                }
            )
    return rows


def _random_feeds(
    model: LoadedModel, batch: int, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    feeds = {}
    for spec in model.manifest.inputs:
        shape = [batch] + [
            d if d > 0 else max(model.manifest.preprocess.num_points, 1) for d in spec.shape[1:]
        ]
        feeds[spec.name] = rng.standard_normal(shape).astype(spec.dtype)
    return feeds


CEILING_POSE_BATCH = 8


def model_ceiling(p: PosePipeline, crops_per_frame: float, budget_s: float) -> dict[str, Any]:
    """Frames/s of the pipeline's two models alone, nothing else running: per frame one
    detector image (batch 1, its best size here) and ``crops_per_frame`` pose crops (calls of
    ``CEILING_POSE_BATCH``, a fraction carried over to the next frame). Two ways to fill the
    cores: (a) one caller, each call on all the intra-op threads (the lanes' ``wide``
    sessions); (b) two callers side by side, each call on one thread (the ``narrow`` ones, as
    the naive app's concurrent requests run). The better of the two bounds what any server of
    these models can do on this machine: the throughput targets are read against it."""
    rng = np.random.default_rng(1)
    det = _random_feeds(p.detector, 1, rng)
    pose = _random_feeds(p.pose_model, CEILING_POSE_BATCH, rng)

    def loop(lane: str, stop_at: float, counts: list[int], k: int) -> None:
        sessions = (p.detector.session, p.pose_model.session)
        pins = [
            s.pinned(lane) if hasattr(s, "pinned") else contextlib.nullcontext() for s in sessions
        ]
        debt = 0.0
        with pins[0], pins[1]:
            while time.perf_counter() < stop_at:
                sessions[0].run(det)
                debt += crops_per_frame
                while debt >= CEILING_POSE_BATCH:
                    sessions[1].run(pose)
                    debt -= CEILING_POSE_BATCH
                counts[k] += 1

    out: dict[str, Any] = {"crops_per_frame": crops_per_frame, "pose_batch": CEILING_POSE_BATCH}
    for name, callers, lane in (("one_caller_fps", 1, "wide"), ("two_callers_fps", 2, "narrow")):
        loop(lane, time.perf_counter() + min(1.0, budget_s / 2), [0], 0)  # warm
        counts = [0] * callers
        t0 = time.perf_counter()
        stop_at = t0 + budget_s
        threads = [
            threading.Thread(target=loop, args=(lane, stop_at, counts, k)) for k in range(callers)
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        out[name] = sum(counts) / (time.perf_counter() - t0)
    out["fps"] = max(out["one_caller_fps"], out["two_callers_fps"])
    return out


# -- (2) in-process pipeline ---------------------------------------------------------------------
def _build(
    rt: Runtime, p: PosePipeline, frame: Frame, max_det: int | None = None, timeout_s: float = 60
) -> BuiltQuery:
    """The frame through the service's one query builder (decode, camera, limits): the built
    query, with its decode time."""
    limits = rt.settings.limits.model_copy(
        update={"max_timeout_ms": int(timeout_s * 1000), "max_detections": max_det or 50}
    )
    options = PoseOptions(timeout_ms=int(timeout_s * 1000), max_detections=max_det)
    depth = frame[1] if p.needs_depth else None
    return build_query(
        frame[0], depth, frame[2], options, limits=limits, pipeline=p, arrived=time.monotonic()
    )


def _query(
    rt: Runtime, p: PosePipeline, frame: Frame, max_det: int | None = None, timeout_s: float = 60
) -> PoseQuery:
    return _build(rt, p, frame, max_det, timeout_s).query


async def _one_frame(rt: Runtime, p: PosePipeline, frame: Frame) -> tuple[float, int, int, float]:
    """(ms, detector batch size, crops, solve ms) of one frame."""
    t0 = time.perf_counter()
    q = await asyncio.to_thread(_query, rt, p, frame)
    result = await p.estimate(q)
    ms = (time.perf_counter() - t0) * 1e3
    return ms, result.batch_detector, result.crops, result.timings_ms.get("solve", 0.0)


async def inprocess_step(
    rt: Runtime, p: PosePipeline, frames: list[Frame], n: int, duration_s: float, warmup_s: float
) -> dict[str, Any]:
    lat: list[float] = []
    batches: list[int] = []
    crops: list[int] = []
    solve: list[float] = []
    t_start = time.monotonic()
    measure_at, end = t_start + warmup_s, t_start + warmup_s + duration_s
    t_last = measure_at

    async def worker(k: int) -> None:
        nonlocal t_last
        i = k
        while time.monotonic() < end:
            started = time.monotonic()
            ms, b, c, solve_ms = await _one_frame(rt, p, frames[i % len(frames)])
            i += n
            if started >= measure_at:
                lat.append(ms)
                batches.append(b)
                crops.append(c)
                solve.append(solve_ms)
                t_last = max(t_last, time.monotonic())

    await asyncio.gather(*(worker(k) for k in range(n)))
    window = max(t_last - measure_at, 1e-9)
    return {
        "concurrency": n,
        "frames": len(lat),
        "throughput_fps": len(lat) / window,
        "p50_ms": float(np.percentile(lat, 50)),
        "p99_ms": float(np.percentile(lat, 99)),
        "mean_det_batch": float(np.mean(batches)),
        "mean_crops": float(np.mean(crops)),
        # solve time per crop over all frames: the cost of each extra object on real outputs
        "solve_ms_per_crop": float(np.sum(solve) / max(np.sum(crops), 1)),
    }


STAGES = ("decode", "preprocess", "detect", "pose", "solve", "refine")


async def every_pipeline(
    rt: Runtime, frames: list[Frame], duration_s: float, warmup_s: float
) -> list[dict[str, Any]]:
    """Each pipeline of the store, one frame at a time for ``duration_s`` after ``warmup_s``
    (with its default refinement; the frames' depth where it takes depth): the p50 frame time
    and the median of each stage's ``timings_ms`` (decode: the query's)."""
    rows = []
    for name, p in sorted(rt.pipelines.items()):
        if p.needs_depth and any(f[1] is None for f in frames):
            rows.append({"pipeline": name, "kind": p.kind, "skipped": "no depth in the inputs"})
            continue
        lat: list[float] = []
        stages: dict[str, list[float]] = {k: [] for k in STAGES}
        t_start = time.monotonic()
        i = 0
        while (started := time.monotonic()) < t_start + warmup_s + duration_s:
            t0 = time.perf_counter()
            built = await asyncio.to_thread(_build, rt, p, frames[i % len(frames)])
            result = await p.estimate(built.query)
            ms = (time.perf_counter() - t0) * 1e3
            i += 1
            if started >= t_start + warmup_s:
                lat.append(ms)
                timings = {**result.timings_ms, "decode": built.decode_ms}
                for k in STAGES:
                    stages[k].append(timings.get(k, 0.0))
        rows.append(
            {
                "pipeline": name,
                "kind": p.kind,
                "needs_depth": p.needs_depth,
                "frames": len(lat),
                "p50_ms": float(np.percentile(lat, 50)) if lat else None,
                "stages_ms": {k: float(np.median(v)) if v else None for k, v in stages.items()},
            }
        )
    return rows


# -- (5) scaling -------------------------------------------------------------------------------
def objects_scaling(rt: Runtime, p: PosePipeline, frame: Frame, budget_s: float) -> list[dict]:
    """Crop, pose-model and solve time for K copies of the frame's best detection."""
    q = _query(rt, p, frame, max_det=max(OBJECT_COUNTS), timeout_s=600)
    det = p.detector_worker.run_now([p.detector_job(q.rgb)])[0]
    if isinstance(det, Exception) or len(det) == 0:
        h, w = q.rgb.shape[:2]
        det = Detections(
            np.array([[w * 0.4, h * 0.4, w * 0.6, h * 0.6]]), np.array([0.9]), np.array([0])
        )
    best = int(np.argmax(det.scores))
    rows = []
    # K copies of one object: lift the object set's max_instances for this measurement
    caps, p.max_instances = p.max_instances, {}
    try:
        for k in OBJECT_COUNTS:
            rows.append(_scaling_row(p, q, det, best, k, budget_s))
    finally:
        p.max_instances = caps
    return rows


def _scaling_row(
    p: PosePipeline, q: PoseQuery, det: Detections, best: int, k: int, budget_s: float
) -> dict:
    """Crop, pose-model and solve medians for ``k`` copies of detection ``best``."""
    dk = Detections(
        np.repeat(det.boxes_xyxy[best : best + 1], k, axis=0),
        np.full(k, float(det.scores[best])),
        np.repeat(det.class_idx[best : best + 1], k),
    )
    crop_ms, pose_ms, solve_ms = [], [], []
    start = time.perf_counter()
    while time.perf_counter() - start < budget_s or len(solve_ms) < 5:
        t0 = time.perf_counter()
        crops = p.crops(q, dk)
        t1 = time.perf_counter()
        outs = p.pose_worker.run_now([c.job for c in crops]) if crops else []
        t2 = time.perf_counter()
        _, s_ms, _ = p.solve_all(crops, list(outs), q)
        crop_ms.append((t1 - t0) * 1e3)
        pose_ms.append((t2 - t1) * 1e3)
        solve_ms.append(s_ms)
    return {
        "objects": k,
        "crops": len(crops),
        "crop_ms": statistics.median(crop_ms),
        "pose_ms": statistics.median(pose_ms),
        "solve_ms": statistics.median(solve_ms),
    }


async def size_scaling(
    rt: Runtime, p: PosePipeline, frame: Frame, factors: tuple[float, ...], budget_s: float
) -> list[dict]:
    rgb = cv2.imdecode(np.frombuffer(frame[0], np.uint8), cv2.IMREAD_COLOR)
    depth = (
        cv2.imdecode(np.frombuffer(frame[1], np.uint8), cv2.IMREAD_UNCHANGED)
        if frame[1] is not None
        else None
    )
    ext = ".jpg" if frame[0][:2] == b"\xff\xd8" else ".png"
    rows = []
    for f in factors:
        size = (round(rgb.shape[1] * f), round(rgb.shape[0] * f))
        img = cv2.imencode(ext, cv2.resize(rgb, size, interpolation=cv2.INTER_AREA))[1].tobytes()
        dep = (
            cv2.imencode(".png", cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST))[
                1
            ].tobytes()
            if depth is not None
            else None
        )
        cam = {k: (v * f if k in ("fx", "fy", "cx", "cy") else v) for k, v in frame[2].items()}
        if "width" in cam:
            cam.update(width=size[0], height=size[1])
        lat = []
        start = time.perf_counter()
        await _one_frame(rt, p, (img, dep, cam))
        while time.perf_counter() - start < budget_s or len(lat) < 5:
            lat.append((await _one_frame(rt, p, (img, dep, cam)))[0])
        rows.append(
            {
                "width": size[0],
                "height": size[1],
                "megapixels": size[0] * size[1] / 1e6,
                "p50_ms": statistics.median(lat),
                "frames": len(lat),
            }
        )
    return rows


# -- the three sections on one runtime ------------------------------------------------------------
async def inprocess_sections(
    store: Path,
    pipeline: str | None,
    frames: list[Frame],
    a: argparse.Namespace,
    frames_with_depth: list[Frame] | None = None,
) -> dict[str, Any]:
    """Sections (1), (2) and (5) on one ``Runtime``; also the pipeline's name, kind, depth need.
    ``frames_with_depth``: the inputs with their depth images, for every pipeline's row of (2)
    (default ``frames``)."""
    rt = Runtime(Settings.model_validate({"store": store}))
    p = rt.pipeline(pipeline)
    await rt.start()
    try:
        out: dict[str, Any] = {"intra_op_threads": rt.settings.onnx.intra_op_threads}
        print("[perf] (1) raw onnxruntime", file=sys.stderr)
        out["raw"] = raw_model_throughput(rt, p, a.budget)
        print("[perf] (2) in-process pipeline", file=sys.stderr)
        out["inprocess"] = [
            await inprocess_step(rt, p, frames, n, a.duration, a.warmup) for n in a.inproc
        ]
        crops = next((s["mean_crops"] for s in out["inprocess"] if s.get("mean_crops")), None)
        if crops:
            print("[perf] (1) the models' ceiling on both cores", file=sys.stderr)
            out["ceiling"] = model_ceiling(p, crops, 2 * a.budget)
        print("[perf] (2) every pipeline at concurrency 1", file=sys.stderr)
        out["pipelines"] = await every_pipeline(
            rt, frames_with_depth or frames, a.duration / 2, a.warmup / 2
        )
        print("[perf] (5) scaling", file=sys.stderr)
        out["objects"] = objects_scaling(rt, p, frames[0], a.budget)
        out["sizes"] = await size_scaling(rt, p, frames[0], a.sizes, a.budget)
        out["pipeline"], out["kind"], out["needs_depth"] = p.name, p.kind, p.needs_depth
    finally:
        await rt.stop()
    return out
