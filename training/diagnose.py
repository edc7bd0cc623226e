"""Where a 2D-keypoint pipeline's poses go wrong: its pose model on the true boxes of a split.

    python -m training.diagnose --data training/data/lmo_v3 --split test_dense \
        --first-frame 150 --frames 60 --store model_store --pipeline lmo-rgb [--oracle]

For the kinds that predict 2D keypoints (``keypoints2d``, ``vectorfield``): every instance at
least 30% visible is cropped from its true visible box (no detector), and the model's keypoints
(image pixels) are compared with the true projections of the keypoints the model predicts (the
nearer of the set and its twin under the object's first symmetry); ADD(-S) < 0.1 d is that of
the pipeline's own solve on those crops. ``--oracle`` instead solves the same instances by
PnP-RANSAC from the true projections plus Gaussian noise of ``sigma`` px per axis: how precise
the keypoints must be for a given ADD(-S) with these keypoints and objects.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from service.eval.bop_io import BopDataset, GtInstance, open_dataset
from service.geometry.metrics import add_or_adds
from service.geometry.pnp import solve_pnp_ransac
from service.geometry.transforms import project_points
from service.inprocess import InProcessPipeline
from service.kinds.detect import Detections
from service.kinds.registry import pose_kind
from service.kinds.solve import CropContext, keypoints2d_image_px, vectorfield_image_px
from service.pipeline.query import PoseOptions, build_query
from service.store.objects import ObjectModel

MIN_VISIB = 0.3
FOUND_AT = 0.1  # ADD(-S) as a fraction of the diameter
ORACLE_SIGMAS_PX = (1.0, 2.0, 3.0, 5.0, 8.0)
KEYPOINT_2D_KINDS = ("keypoints2d", "vectorfield")


@dataclass(frozen=True)
class Crop:
    """One true instance as its pipeline's solver sees it, with its model outputs."""

    gt: GtInstance
    ctx: CropContext
    outputs: dict[str, np.ndarray]


def keypoint_errors_px(
    uv_px: np.ndarray, obj: ObjectModel, gt: GtInstance, K: np.ndarray
) -> np.ndarray:
    """(K,) distances of ``uv_px`` to the true projections of ``obj.keypoints_mm``, or of their
    twin under the object's first discrete symmetry where that is nearer on average."""
    sets = [obj.keypoints_mm]
    if obj.symmetries_discrete:
        S = obj.symmetries_discrete[0]
        sets.append(obj.keypoints_mm @ S[:3, :3].T + S[:3, 3])
    errs = [
        np.linalg.norm(
            uv_px - project_points(kp, gt.R_cam_from_obj, gt.t_cam_from_obj_mm, K), axis=1
        )
        for kp in sets
    ]
    return min(errs, key=lambda e: float(e.mean()))


def image_keypoints_px(kind: str, outputs: dict[str, np.ndarray], ctx: CropContext) -> np.ndarray:
    """The crop's keypoints in image pixels as the kind's solver reads them."""
    if kind == "keypoints2d":
        return keypoints2d_image_px(outputs, ctx)[0]
    return vectorfield_image_px(outputs, ctx).uv_px


def relative_add(R: np.ndarray, t_mm: np.ndarray, gt: GtInstance, obj: ObjectModel) -> float:
    """ADD(-S) of a pose over the object's diameter."""
    err = add_or_adds(
        R, t_mm, gt.R_cam_from_obj, gt.t_cam_from_obj_mm, obj.pts_obj_mm, symmetric=obj.symmetric
    )
    return float(err) / obj.diameter_mm


def true_box_crops(
    runner: InProcessPipeline, ds: BopDataset, images: Sequence[tuple[int, int]]
) -> Iterator[tuple[Crop, np.ndarray]]:
    """Each instance >= ``MIN_VISIB`` visible of ``images``, cropped from its true visible box
    and run through the pose model; with the image's intrinsics."""
    p = runner.pipeline
    limits = runner.settings.limits
    for scene, im in images:
        gts = [g for g in ds.gt(scene, im) if g.visib_fract >= MIN_VISIB and g.bbox_visib]
        gts = [g for g in gts if g.obj_id in p.pose_model.manifest.classes]
        if not gts:
            continue
        depth_path = ds.depth_path(scene, im)
        depth = depth_path.read_bytes() if p.needs_depth and depth_path is not None else None
        built = build_query(
            ds.rgb_path(scene, im).read_bytes(),
            depth,
            ds.camera(scene, im),
            PoseOptions(max_detections=len(gts)),
            limits=limits,
            pipeline=p,
            arrived=time.monotonic(),
        )
        boxes = np.array([[x, y, x + w, y + h] for x, y, w, h in (g.bbox_visib for g in gts)])
        det = Detections(boxes, np.ones(len(gts)), np.zeros(len(gts), np.int64))
        crops = p.crops(built.query, det, object_ids=[g.obj_id for g in gts])
        outputs = p.pose_worker.run_now([c.job for c in crops])
        for c, out, g in zip(crops, outputs, gts, strict=True):
            if isinstance(out, Exception):
                raise out
            yield Crop(g, c.ctx, out), ds.K(scene, im)


def diagnose(
    store: str | Path,
    pipeline: str,
    data: str | Path,
    split: str,
    *,
    frames: int,
    first_frame: int = 0,
    oracle: bool = False,
    seed: int = 0,
) -> dict[str, Any]:
    """The keypoint errors and ADD(-S) on true boxes (or, with ``oracle``, ADD(-S) from noisy
    true keypoints per sigma) of ``pipeline`` over ``frames`` images after ``first_frame``."""
    ds = open_dataset(data, split)
    images = sorted((s, i) for s in ds.scene_ids for i in ds.image_ids(s))
    images = images[first_frame : first_frame + frames]
    runner = InProcessPipeline(
        Path(store), pipeline, onnx={"intra_op_threads": 1}, batching={"warmup": False}
    )
    kind = runner.pipeline.kind
    if kind not in KEYPOINT_2D_KINDS:
        runner.close()
        needs = ", ".join(KEYPOINT_2D_KINDS)
        raise SystemExit(f"{pipeline} is a {kind} pipeline; this needs one of {needs}")
    solve = pose_kind(kind).solve
    rng = np.random.default_rng(seed)
    errors: list[np.ndarray] = []
    rel: list[float] = []
    noisy: list[list[float]] = []
    try:
        for crop, K in true_box_crops(runner, ds, images):
            obj = crop.ctx.obj
            if oracle:
                true_uv = project_points(
                    obj.keypoints_mm, crop.gt.R_cam_from_obj, crop.gt.t_cam_from_obj_mm, K
                )
                row = []
                for sigma in ORACLE_SIGMAS_PX:
                    uv = true_uv + rng.normal(0.0, sigma, true_uv.shape)
                    res = solve_pnp_ransac(obj.keypoints_mm, uv, K)
                    row.append(
                        relative_add(res.R_cam_from_obj, res.t_cam_from_obj_mm, crop.gt, obj)
                    )
                noisy.append(row)
                continue
            try:
                uv = image_keypoints_px(kind, crop.outputs, crop.ctx)
                errors.append(keypoint_errors_px(uv, obj, crop.gt, K))
                sol = solve(crop.outputs, crop.ctx)
                rel.append(relative_add(sol.R_cam_from_obj, sol.t_cam_from_obj_mm, crop.gt, obj))
            except Exception:  # noqa: BLE001 - a crop the solver refuses counts as a miss
                rel.append(float("inf"))
    finally:
        runner.close()
    out: dict[str, Any] = {
        "store": str(store),
        "pipeline": pipeline,
        "kind": kind,
        "split": split,
        "images": len(images),
        "first_frame": first_frame,
    }
    if oracle:
        a = np.array(noisy)
        out["instances"] = len(a)
        out["oracle"] = {
            f"{s:g}": float(100 * np.mean(a[:, j] < FOUND_AT))
            for j, s in enumerate(ORACLE_SIGMAS_PX)
        }
        return out
    e = np.array(errors) if errors else np.zeros((0, 0))
    out.update(
        instances=len(rel),
        voted=len(errors),
        keypoint_median_px=np.median(e, axis=0).round(2).tolist() if len(e) else [],
        mean_error_median_px=float(np.median(e.mean(axis=1))) if len(e) else None,
        under_5px_pct=float(100 * np.mean(e < 5.0)) if len(e) else None,
        add_found_pct=float(100 * np.mean(np.array(rel) < FOUND_AT)) if rel else None,
        add_median_d=float(np.median(rel)) if rel else None,
    )
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--split", default="test_dense")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--first-frame", type=int, default=150)
    ap.add_argument("--store", default="model_store")
    ap.add_argument("--pipeline", default="lmo-rgb")
    ap.add_argument("--oracle", action="store_true")
    ap.add_argument("--out", help="also write the figures to this JSON file")
    a = ap.parse_args(argv)
    r = diagnose(
        a.store,
        a.pipeline,
        a.data,
        a.split,
        frames=a.frames,
        first_frame=a.first_frame,
        oracle=a.oracle,
    )
    text = json.dumps(r, indent=1)
    print(text)
    if a.out:
        Path(a.out).write_text(text + "\n")


if __name__ == "__main__":
    main()
