"""``sextant eval``: run an estimator over a BOP dataset and score it, or score a results CSV.

    sextant eval --dataset DIR [--split test] [--targets FILE] (--url URL [--pipeline NAME] |
                 --pipeline NAME [--store DIR]) [--out DIR]
    sextant eval --score RESULTS.csv --dataset DIR [--targets FILE] [--out DIR]

Writes ``results.csv`` (when running), ``scores.json``, ``report.md`` and ``curves/*.png`` to
``--out`` and prints the per-object table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from service.errors import SextantError
from service.eval.bop_io import load_targets, open_dataset, read_results_csv, targets_from_gt
from service.eval.errors import compute_errors
from service.eval.estimators import http_estimator, inprocess_estimator
from service.eval.report import markdown_table, write_report
from service.eval.runner import RunTimings, run_eval, speed_summary
from service.eval.scoring import score_errors

__all__ = ["add_eval_parser", "main_eval"]


def add_eval_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``eval`` subcommand to an argparse subparsers object (sets ``func``)."""
    p = subparsers.add_parser(
        "eval",
        help="evaluate on a BOP dataset (BOP 2019 AR, ADD(-S), 2D proj, 5°5cm)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--dataset",
        type=Path,
        required=True,
        help="BOP dataset folder (with models_eval/ or models/ and the split)",
    )
    p.add_argument("--split", default="test", help="split folder name (default test)")
    p.add_argument(
        "--targets",
        type=Path,
        default=None,
        help="test_targets_bop19.json-style file (default: every gt instance)",
    )
    src = p.add_mutually_exclusive_group()
    src.add_argument("--url", default=None, help="a running service, e.g. http://127.0.0.1:8080")
    src.add_argument(
        "--score",
        type=Path,
        default=None,
        metavar="RESULTS.csv",
        help="only score an existing BOP results CSV",
    )
    p.add_argument(
        "--pipeline",
        default=None,
        help="alone: run this pipeline in process; with --url: the server's pipeline "
        "to use (default: the server's default)",
    )
    p.add_argument(
        "--store",
        type=Path,
        default=Path("model_store"),
        help="with --pipeline: the model store (default model_store)",
    )
    p.add_argument(
        "--refine",
        choices=["none", "icp"],
        default=None,
        help="the requests' refine option (default: the pipeline's own, e.g. icp for lmo-rgbd)",
    )
    p.add_argument("--api-key", default=None, help="with --url: API key")
    p.add_argument("--timeout", type=float, default=60.0, help="with --url: seconds per request")
    p.add_argument("--no-vsd", action="store_true", help="skip VSD even when depth is present")
    p.add_argument(
        "--out", type=Path, default=None, help="output folder (default runs/eval/<dataset>-<split>)"
    )
    p.set_defaults(func=main_eval)
    return p


def _estimator(args: argparse.Namespace) -> Any:
    if args.url:
        return http_estimator(
            args.url,
            pipeline=args.pipeline,
            api_key=args.api_key,
            timeout_s=args.timeout,
            refine=args.refine,
        )
    return inprocess_estimator(args.store, args.pipeline, args.refine)


def _score_progress(done: int, total: int) -> None:
    sys.stderr.write(f"\r[score] {done}/{total} images" + ("\n" if done == total else ""))
    sys.stderr.flush()


def main_eval(args: argparse.Namespace) -> int:
    """Run ``sextant eval``; returns the process exit code (0 ok, 2 usage or data error)."""
    if args.score and args.pipeline:
        print("sextant eval: --score scores a file; it takes no --pipeline", file=sys.stderr)
        return 2
    if not (args.score or args.url or args.pipeline):
        print(
            "sextant eval: give --url URL, --pipeline NAME or --score RESULTS.csv", file=sys.stderr
        )
        return 2
    out = args.out or Path("runs") / "eval" / f"{Path(args.dataset).resolve().name}-{args.split}"
    try:
        ds = open_dataset(args.dataset, args.split)
        targets = load_targets(args.targets) if args.targets else targets_from_gt(ds)
        if args.score:
            rows = read_results_csv(args.score)
            per_image = {(r.scene_id, r.im_id): r.time_s for r in rows}
            speed = speed_summary(per_image.values())
        else:
            timings = RunTimings()
            rows = run_eval(
                args.dataset,
                split=args.split,
                targets=targets,
                estimator=_estimator(args),
                out_dir=out,
                timings=timings,
            )
            speed = speed_summary(timings.per_image_s, timings.stages_ms)
            speed["failed_images"] = len(timings.failures)
        errs = compute_errors(ds, targets, rows, with_vsd=not args.no_vsd, progress=_score_progress)
        scores = score_errors(errs, ds.models_info)
    except SextantError as exc:
        print(f"sextant eval: {exc.detail}", file=sys.stderr)
        return 2
    scores["speed"] = speed
    scores["source"] = {
        "dataset": str(args.dataset),
        "split": args.split,
        "targets": str(args.targets) if args.targets else None,
        "results": str(args.score) if args.score else str(out / "results.csv"),
    }
    paths = write_report(out, scores, title=f"sextant eval: {Path(args.dataset).name} {args.split}")
    print(markdown_table(scores))
    bop = scores["bop19"]
    ar = "–" if bop["AR"] is None else f"{100 * bop['AR']:.1f}"
    note = "" if bop["vsd_available"] else " (MSSD and MSPD only)"
    print(f"\nBOP19 AR{note}: {ar}   report: {paths['report']}")
    return 0
