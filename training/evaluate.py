"""Evaluate the bundled pipelines on a held-out synthetic split, with the service's own code.

    python -m training.evaluate --data training/data/lmo_syn --split test [--frames 500]

``sextant eval --pipeline`` for training: each pipeline (lmo-rgb: detector + lmo-kp2d + PnP;
lmo-pvnet: + vector fields, voting, PnP; lmo-rgbd: + lmo-nocs, Umeyama on the depth; lmo-kp3d:
+ 3D keypoints, Kabsch) runs in this process
(``service.inprocess.InProcessPipeline``) over the targets of the first ``--frames`` images, and
``service.eval`` scores its poses (ADD(-S) < 0.1 d, AUC, 2D projection, BOP 2019 AR) exactly as
``sextant eval`` does. On top, ``service.eval.detections`` gives the detector recall of the
detection boxes behind the returned poses. Writes ``--out`` (the scores of every pipeline), a
``sextant eval`` report folder per pipeline beside it, and prints markdown tables.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from service.eval.bop_io import Target, open_dataset, targets_from_gt
from service.eval.detections import Detection, detector_recall
from service.eval.errors import compute_errors
from service.eval.report import write_report
from service.eval.runner import Estimate, RunTimings, pose_to_estimate, run_eval, speed_summary
from service.eval.scoring import score_errors
from service.eval.sizes import SizedPose, size_scores
from service.inprocess import InProcessPipeline
from training.bop_write import copy_models
from training.lmo import OBJ_NAMES, add_lmo_dir_arg
from training.paths import CKPT_DIR

__all__ = ["PIPELINES", "evaluate", "markdown", "recording_estimator", "side_by_side"]

PIPELINES = (
    "lmo-rgb",
    "lmo-rgb-nocs",
    "lmo-pvnet",
    "lmo-rgbd",
    "lmo-rgbd+none",
    "lmo-kp3d",
    "lmo-dense",
    "lmo-dense+none",
)
# "<pipeline>+icp" / "<pipeline>+none": the pipeline with the request option refine=icp (ICP of
# the object's points onto the depth points of its box) / refine=none; a plain name leaves
# refine unset (the pipeline's default)
REFINE_SUFFIXES = ("icp", "none")


def split_name(name: str) -> tuple[str, str | None]:
    """``lmo-dense+icp`` -> ("lmo-dense", "icp"); a plain name -> (name, None)."""
    base, sep, refine = name.rpartition("+")
    return (base, refine) if sep and refine in REFINE_SUFFIXES else (name, None)


def recording_estimator(
    runner: InProcessPipeline,
    detections: list[list[Detection]],
    sizes: list[list[SizedPose]] | None = None,
    refine: str | None = None,
) -> Any:
    """``sextant eval``'s in-process estimator that also appends each call's detections (the
    boxes behind the returned poses) to ``detections``, one list per call, failed calls too,
    and, with ``sizes``, the poses that carry an estimated size; ``refine`` is the request
    option (None: the pipeline's default)."""

    def estimate(rgb: bytes, depth: bytes | None, camera: dict[str, float]) -> list[Estimate]:
        found: list[Detection] = []
        detections.append(found)
        sized: list[SizedPose] = []
        if sizes is not None:
            sizes.append(sized)
        result, decode_ms = runner.estimate_bytes(rgb, depth, camera, refine=refine)
        timings = {**result.timings_ms, "decode": decode_ms}
        found.extend(Detection(p.object_id, p.detection_score, p.bbox_xyxy) for p in result.poses)
        sized.extend(
            SizedPose(
                p.object_id,
                p.confidence,
                p.R_cam_from_obj,
                p.t_cam_from_obj_m * 1000.0,
                np.asarray(p.size_m) * 1000.0,
            )
            for p in result.poses
            if p.size_m is not None
        )
        return [
            pose_to_estimate(
                p.object_id, p.confidence, p.R_cam_from_obj, p.t_cam_from_obj_m, timings
            )
            for p in result.poses
        ]

    return estimate


def first_frames(targets: Sequence[Target], frames: int | None, *, skip: int = 0) -> list[Target]:
    """The targets of the first ``frames`` target images (by scene and image id) after the first
    ``skip`` of them (validation frames beside the reported ones); all the rest if None."""
    images = sorted({(t.scene_id, t.im_id) for t in targets})[skip:]
    keep = set(images if frames is None else images[:frames])
    return [t for t in targets if (t.scene_id, t.im_id) in keep]


def evaluate(
    store: str | Path,
    data: str | Path,
    split: str = "test",
    *,
    frames: int | None = None,
    first_frame: int = 0,
    pipelines: Sequence[str] = PIPELINES,
    reports_dir: str | Path | None = None,
    threads: int | None = None,
    with_vsd: bool = False,
) -> dict[str, Any]:
    """Run and score each pipeline of ``store`` on ``data/split``; returns the summary.

    The summary: ``{dataset, split, frames, pipelines: {name: {pose_model, scores}}}`` with
    ``scores`` as ``sextant eval`` writes them to ``scores.json`` (less the curves), plus
    ``scores["detector"]`` (``service.eval.detections.detector_recall``).
    """
    ds = open_dataset(data, split)
    targets = first_frames(targets_from_gt(ds), frames, skip=first_frame)
    images = sorted({(t.scene_id, t.im_id) for t in targets})
    gts = {img: ds.gt(*img) for img in images}
    summary: dict[str, Any] = {
        "dataset": str(data),
        "split": split,
        "frames": len(images),
        "first_frame": first_frame,
        "pipelines": {},
    }
    settings = {} if threads is None else {"onnx": {"intra_op_threads": threads}}
    for name in pipelines:
        pipeline, refine = split_name(name)
        runner = InProcessPipeline(store, pipeline, **settings)
        out = Path(reports_dir) / name if reports_dir is not None else None
        calls: list[list[Detection]] = []
        sizes: list[list[SizedPose]] = []
        timings = RunTimings()
        try:
            rows = run_eval(
                data,
                split=split,
                targets=targets,
                estimator=recording_estimator(runner, calls, sizes, refine),
                out_dir=out,
                timings=timings,
            )
        finally:
            runner.close()
        if len(calls) != len(images):
            raise RuntimeError(f"{name}: {len(calls)} estimator calls for {len(images)} images")
        errs = compute_errors(ds, targets, rows, with_vsd=with_vsd)
        scores = score_errors(errs, ds.models_info)
        scores["speed"] = speed_summary(timings.per_image_s, timings.stages_ms)
        scores["speed"]["failed_images"] = len(timings.failures)
        found = dict(zip(images, calls, strict=True))
        scores["detector"] = detector_recall(targets, gts, found)
        # the real-photograph issue's definition: gts at least 30% visible
        scores["detector_visib30"] = detector_recall(targets, gts, found, min_visib=0.3)
        scores["sizes"] = size_scores(
            targets, gts, dict(zip(images, sizes, strict=True)), ds.models_info
        )
        if out is not None:
            write_report(out, scores, title=f"{name} on {split}", names=OBJ_NAMES)
        scores.pop("curves", None)
        summary["pipelines"][name] = {
            "pose_model": runner.pipeline.manifest.pose_model,
            "scores": scores,
        }
    return summary


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f}"


def markdown(summary: dict[str, Any]) -> str:
    """Objects as columns: per pipeline its detector recall and ADD(-S) < 0.1 d, then AR."""
    pipes = summary["pipelines"]
    obj_ids = sorted({int(o) for p in pipes.values() for o in p["scores"]["per_object"]})
    names = [OBJ_NAMES.get(o, str(o)) for o in obj_ids]
    lines = [
        f"Held-out synthetic split `{summary['split']}`, {summary['frames']} frames, scored by "
        "`service.eval` as `sextant eval` scores it (targets: instances with visib_fract >= "
        "0.1). Mean: unweighted over objects; detector recall: pooled over instances, from the "
        "detection boxes behind the poses a pipeline returns (a detection it could not solve "
        "counts as missed).",
        "",
        "| | " + " | ".join(names) + " | mean |",
        "|---" * (len(names) + 2) + "|",
    ]
    first = next(iter(pipes.values()), None)
    if first is not None:
        per = first["scores"]["per_object"]
        counts = [per.get(str(o), {}).get("n_targets", 0) for o in obj_ids]
        lines.append("| instances | " + " | ".join(map(str, counts)) + f" | {sum(counts)} |")
    for name, p in pipes.items():
        for key, label in (("detector", ""), ("detector_visib30", ", visib_fract >= 0.3")):
            det = p["scores"].get(key)
            if det is None:  # a record from before the figure existed
                continue
            rec = [det["per_object"].get(str(o), {}).get("recall") for o in obj_ids]
            lines.append(
                f"| {name}: detector recall (boxes of its poses, IoU >= 0.5{label}) | "
                + " | ".join(_pct(v) for v in rec)
                + f" | {_pct(det['recall'])} |"
            )
    for name, p in pipes.items():
        s = p["scores"]
        add = [s["per_object"].get(str(o), {}).get("ADD(-S)_0.1d") for o in obj_ids]
        lines.append(
            f"| {name} ({p['pose_model']}): ADD(-S) < 0.1 d | "
            + " | ".join(_pct(v) for v in add)
            + f" | {_pct(s['mean_over_objects'].get('ADD(-S)_0.1d'))} |"
        )
    lines.append("")
    for name, p in pipes.items():
        s = p["scores"]
        bop = s["bop19"]
        ar = "AR" if bop["vsd_available"] else "AR (MSSD and MSPD only)"
        occ = s.get("by_visibility", {}).get("visib<0.5", {})
        lines.append(
            f"- {name}: BOP19 {ar} {_pct(bop['AR'])}; detector false positives per frame "
            f"{s['detector']['false_positives_per_image'] or 0:.2f}; ADD(-S) < 0.1 d on the "
            f"{occ.get('n_targets', 0)} heavily occluded targets (visib_fract < 0.5) "
            f"{_pct(occ.get('ADD(-S)_0.1d'))}."
        )
    return "\n".join(lines)


SIDE_BY_SIDE = (  # (column, key of mean_over_objects)
    ("ADD(-S) < 0.1 d", "ADD(-S)_0.1d"),
    ("ADD(-S) AUC", "ADD(-S)_AUC"),
    ("2D proj 5 px", "proj_5px"),
    ("5°5cm", "5deg5cm"),
    ("AR_MSSD", "AR_MSSD"),
    ("AR_MSPD", "AR_MSPD"),
    ("det P", "det_precision"),
    ("det R", "det_recall"),
)


def side_by_side(summary: dict[str, Any]) -> str:
    """One row per pipeline: the means over objects of the classic and BOP metrics, ADD(-S) on
    the heavily occluded targets, detector recall (all targets, and those at least 30% visible)
    and the median time per frame."""
    cols = [c for c, _ in SIDE_BY_SIDE]
    lines = [
        "| pipeline (pose model) | "
        + " | ".join(cols)
        + " | ADD(-S), visib < 0.5 | detector recall | detector recall, visib >= 0.3 "
        "| ms / frame | 3D IoU 50 | 3D IoU 75 | scale error |",
        "|---" + "|---:" * (len(cols) + 7) + "|",
    ]
    for name, p in summary["pipelines"].items():
        s = p["scores"]
        mean = s["mean_over_objects"]
        occ = s.get("by_visibility", {}).get("visib<0.5", {})
        size = s.get("sizes") or {}
        lines.append(
            f"| {name} ({p['pose_model']}) | "
            + " | ".join(_pct(mean.get(k)) for _, k in SIDE_BY_SIDE)
            + f" | {_pct(occ.get('ADD(-S)_0.1d'))} | {_pct(s['detector']['recall'])} | "
            f"{_pct((s.get('detector_visib30') or {}).get('recall'))} | "
            f"{s['speed']['median_latency_ms']:.0f} | {_pct(size.get('iou50'))} | "
            f"{_pct(size.get('iou75'))} | {_pct(size.get('median_scale_error'))} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Evaluate the bundled pipelines (as sextant eval)")
    ap.add_argument("--data", default="training/data/lmo_syn")
    ap.add_argument("--split", default="test")
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument(
        "--first-frame",
        type=int,
        default=0,
        help="skip this many target images first (e.g. validation frames after the reported ones)",
    )
    ap.add_argument("--store", default="model_store")
    ap.add_argument(
        "--pipeline",
        action="append",
        default=None,
        help=f"pipeline to run, NAME+icp / NAME+none with refine=icp / none (repeatable; "
        "default those of "
        f"{', '.join(PIPELINES)} in the store)",
    )
    ap.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads")
    ap.add_argument("--vsd", action="store_true", help="also VSD (slow: renders depth on CPU)")
    add_lmo_dir_arg(ap, " (for datasets generated without models_eval/)")
    ap.add_argument("--out", default=str(CKPT_DIR / "eval.json"))
    a = ap.parse_args(argv)
    copy_models(a.data, a.lmo_dir)  # datasets generated before the generator copied them
    t0 = time.time()
    out = Path(a.out)
    summary = evaluate(
        a.store,
        a.data,
        a.split,
        frames=a.frames,
        first_frame=a.first_frame,
        pipelines=a.pipeline
        or [
            p
            for p in PIPELINES
            if (Path(a.store) / "pipelines" / f"{split_name(p)[0]}.json").exists()
        ],
        reports_dir=out.with_suffix(""),
        threads=a.threads,
        with_vsd=a.vsd,
    )
    summary["wall_s"] = time.time() - t0
    summary["command"] = "python -m training.evaluate " + " ".join(argv or sys.argv[1:])
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(summary, indent=1) + "\n")
    print(markdown(summary))
    print()
    print(side_by_side(summary))


if __name__ == "__main__":
    main()
