"""Running an estimator over the target images of a BOP dataset, collecting BOP result rows.

The estimator is a plain callable (see :class:`Estimator`): it takes the encoded RGB image, the
encoded depth PNG (or None), and the camera ``{fx, fy, cx, cy, depth_scale}`` (pixels; depth_scale
= mm per depth unit, as BOP and the service's API spell it) and returns its pose estimates. The
HTTP client and the in-process pipeline are two such callables; tests pass a function.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TextIO

import numpy as np
from numpy.typing import ArrayLike, NDArray

from service.errors import SextantError, ShapeError
from service.eval.bop_io import (
    ResultRow,
    Target,
    load_targets,
    open_dataset,
    targets_from_gt,
    write_results_csv,
)

__all__ = ["Estimate", "Estimator", "run_eval", "speed_summary", "as_estimate", "RunTimings"]


@dataclass(frozen=True)
class Estimate:
    """One pose estimate: camera-from-object ``R_cam_from_obj`` (3, 3), ``t_cam_from_obj_mm``
    (3,) in mm, a confidence ``score``, and the request's per-stage ``timings_ms``."""

    obj_id: int
    score: float
    R_cam_from_obj: NDArray[np.float64]
    t_cam_from_obj_mm: NDArray[np.float64]
    timings_ms: Mapping[str, float] = field(default_factory=dict)


class Estimator(Protocol):
    def __call__(
        self, rgb: bytes, depth: bytes | None, camera: dict[str, float]
    ) -> Sequence[Estimate | tuple[Any, ...]]: ...


def as_estimate(e: Estimate | Sequence[Any]) -> Estimate:
    """An :class:`Estimate` from itself or a tuple ``(obj_id, score, R, t_mm[, timings_ms])``."""
    if isinstance(e, Estimate):
        obj_id, score, R, t, timings = (
            e.obj_id,
            e.score,
            e.R_cam_from_obj,
            e.t_cam_from_obj_mm,
            e.timings_ms,
        )
    elif len(e) in (4, 5):
        obj_id, score, R, t = e[:4]
        timings = e[4] if len(e) == 5 else {}
    else:
        raise ShapeError("an estimate is (obj_id, score, R, t_mm[, timings_ms])", field="estimate")
    R_arr = np.asarray(R, dtype=np.float64)
    t_arr = np.asarray(t, dtype=np.float64).reshape(-1)
    if R_arr.shape != (3, 3) or t_arr.shape != (3,):
        raise ShapeError(
            f"estimate R must be (3, 3) and t (3,), got {R_arr.shape}, {t_arr.shape}",
            field="estimate",
        )
    return Estimate(int(obj_id), float(score), R_arr, t_arr, dict(timings or {}))


@dataclass
class RunTimings:
    """Wall time per image (s) and the estimator's per-stage times (ms) per image."""

    per_image_s: list[float] = field(default_factory=list)
    stages_ms: dict[str, list[float]] = field(default_factory=dict)
    failures: list[dict[str, Any]] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {
            "per_image_s": self.per_image_s,
            "stages_ms": self.stages_ms,
            "failures": self.failures,
        }


def speed_summary(
    per_image_s: Iterable[float], stages_ms: Mapping[str, Sequence[float]] | None = None
) -> dict[str, Any]:
    """``{images, images_per_s, mean_time_per_image_s, median_latency_ms, stage_median_ms}``;
    times <= 0 (BOP's -1 = unknown) are left out."""
    t = np.array([x for x in per_image_s if x > 0], dtype=np.float64)
    out: dict[str, Any] = {"images_timed": int(t.size)}
    if t.size:
        out["images_per_s"] = float(t.size / t.sum())
        out["mean_time_per_image_s"] = float(t.mean())
        out["median_latency_ms"] = float(np.median(t) * 1000.0)
    if stages_ms:
        med = {k: float(np.median(v)) for k, v in stages_ms.items() if len(v)}
        if med:
            out["stage_median_ms"] = med
    return out


def _progress(stream: TextIO, done: int, total: int, t0: float) -> None:
    rate = done / max(time.perf_counter() - t0, 1e-9)
    end = "\n" if done == total else ""
    stream.write(f"\r[eval] {done}/{total} images, {rate:.2f} img/s{end}")
    stream.flush()


def run_eval(
    dataset_dir: str | Path,
    *,
    split: str = "test",
    targets: str | Path | Sequence[Target] | None = None,
    estimator: Callable[[bytes, bytes | None, dict[str, float]], Sequence[Any]],
    out_dir: str | Path | None = None,
    progress: TextIO | None = sys.stderr,
    timings: RunTimings | None = None,
) -> list[ResultRow]:
    """Call ``estimator`` on every target image; return (and write) the BOP result rows.

    Args:
        dataset_dir: a BOP dataset folder (see ``bop_io``); ``split`` names its split folder.
        targets: a BOP targets JSON file or a list of targets; None = all gt instances.
        estimator: ``(rgb_bytes, depth_bytes | None, camera) -> [Estimate or tuple]``.
        out_dir: when given, ``results.csv`` (BOP format) and ``timings.json`` are written there.
        progress: stream for the progress line (None = quiet).
        timings: filled with per-image wall times, stage timings and failures when given.

    An estimator raising a :class:`~service.errors.SextantError` counts as an image with no
    estimates (recorded in ``timings.failures``); any other exception stops the run.
    Row ``time`` is the wall time of the estimator call for the image, in seconds.
    """
    ds = open_dataset(dataset_dir, split)
    if targets is None:
        tg: Sequence[Target] = targets_from_gt(ds)
    elif isinstance(targets, (str, Path)):
        tg = load_targets(targets)
    else:
        tg = targets
    images = sorted({(t.scene_id, t.im_id) for t in tg})
    rec = timings if timings is not None else RunTimings()
    rows: list[ResultRow] = []
    t_start = time.perf_counter()
    for n, (scene_id, im_id) in enumerate(images, start=1):
        rgb = ds.rgb_path(scene_id, im_id).read_bytes()
        dpath = ds.depth_path(scene_id, im_id)
        depth = dpath.read_bytes() if dpath is not None else None
        camera = ds.camera(scene_id, im_id)
        t0 = time.perf_counter()
        try:
            ests = [as_estimate(e) for e in estimator(rgb, depth, camera)]
        except SextantError as exc:
            ests = []
            rec.failures.append(
                {
                    "scene_id": scene_id,
                    "im_id": im_id,
                    "error": type(exc).__name__,
                    "detail": exc.detail,
                }
            )
        dt = time.perf_counter() - t0
        rec.per_image_s.append(dt)
        if ests:
            for k, v in ests[0].timings_ms.items():
                rec.stages_ms.setdefault(k, []).append(float(v))
        rows.extend(
            ResultRow(scene_id, im_id, e.obj_id, e.score, e.R_cam_from_obj, e.t_cam_from_obj_mm, dt)
            for e in ests
        )
        if progress is not None:
            _progress(progress, n, len(images), t_start)
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        write_results_csv(out / "results.csv", rows)
        (out / "timings.json").write_text(json.dumps(rec.to_json(), indent=1) + "\n")
    return rows


def pose_to_estimate(
    obj_id: int,
    score: float,
    rotation: ArrayLike,
    translation_m: ArrayLike,
    timings_ms: Mapping[str, float],
) -> Estimate:
    """An estimate from an API pose (rotation 3x3 camera-from-object, translation in metres)."""
    t_mm = np.asarray(translation_m, dtype=np.float64).reshape(3) * 1000.0
    return as_estimate((obj_id, score, np.asarray(rotation, dtype=np.float64), t_mm, timings_ms))
