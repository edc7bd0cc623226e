"""training/evaluate.py runs the service's pipelines and scores them as ``sextant eval`` does."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from service.eval.bop_io import Target
from service.eval.cli import add_eval_parser
from service.testing.stores import OBJECT_ID
from training.evaluate import evaluate, first_frames, markdown, side_by_side, split_name

PIPELINES = ("test-keypoints2d", "test-keypoints3d")


@pytest.mark.slow
def test_scores_are_sextant_evals_and_the_poses_are_found(
    store_and_dataset: tuple[Path, Path], tmp_path: Path
) -> None:
    store, data = store_and_dataset
    summary = evaluate(store, data, "test", pipelines=PIPELINES, reports_dir=tmp_path / "rep")
    assert summary["frames"] == 1
    for name in PIPELINES:
        scores = summary["pipelines"][name]["scores"]
        obj = scores["per_object"][str(OBJECT_ID)]
        assert obj["n_targets"] == 1 and obj["ADD(-S)_0.1d"] == 1.0
        assert scores["detector"]["recall"] == 1.0
        assert scores["detector"]["false_positives"] == 0
        assert (tmp_path / "rep" / name / "report.md").exists()
    md = markdown(summary)
    assert (
        "| test-keypoints2d: detector recall (boxes of its poses, IoU >= 0.5) | 100.0 | 100.0 |"
        in md
    )
    assert "| test-keypoints3d (pose-keypoints3d): ADD(-S) < 0.1 d | 100.0 | 100.0 |" in md
    rows = side_by_side(summary).splitlines()[2:]
    assert [r.split(" | ")[0] for r in rows] == [
        "| test-keypoints2d (pose-keypoints2d)",
        "| test-keypoints3d (pose-keypoints3d)",
    ]
    assert all(r.split(" | ")[1] == "100.0" for r in rows)  # ADD(-S) < 0.1 d

    # `sextant eval --pipeline` on the same data reports the same scores
    parser = argparse.ArgumentParser(prog="sextant")
    add_eval_parser(parser.add_subparsers(dest="command", required=True))
    out = tmp_path / "cli"
    args = parser.parse_args(
        ["eval", "--dataset", str(data), "--pipeline", PIPELINES[0], "--store", str(store)]
        + ["--no-vsd", "--out", str(out)]
    )
    assert args.func(args) == 0
    cli = json.loads((out / "scores.json").read_text())
    ours = summary["pipelines"][PIPELINES[0]]["scores"]
    for key in ("per_object", "mean_over_objects", "bop19", "detection", "counts"):
        assert cli[key] == ours[key], key


def test_a_suffix_names_the_refine_option() -> None:
    assert split_name("lmo-dense+icp") == ("lmo-dense", "icp")
    assert split_name("lmo-rgbd+none") == ("lmo-rgbd", "none")
    assert split_name("lmo-rgbd") == ("lmo-rgbd", None)  # the pipeline's default
    assert split_name("a+b") == ("a+b", None)


@pytest.mark.slow
def test_the_refined_variant_runs_with_icp(
    store_and_dataset: tuple[Path, Path], tmp_path: Path
) -> None:
    store, data = store_and_dataset
    names = [PIPELINES[1], PIPELINES[1] + "+icp"]  # the RGB-D pipeline, then refined
    summary = evaluate(store, data, "test", pipelines=names, reports_dir=tmp_path / "rep")
    plain, refined = (summary["pipelines"][n]["scores"] for n in names)
    assert plain["speed"]["stage_median_ms"]["refine"] == 0.0
    assert refined["speed"]["stage_median_ms"]["refine"] > 0.0
    assert refined["per_object"][str(OBJECT_ID)]["n_targets"] == 1


def test_first_frames_keeps_whole_images() -> None:
    tg = [Target(0, 2, 1, 1), Target(0, 0, 1, 1), Target(0, 0, 5, 2), Target(1, 0, 1, 1)]
    assert first_frames(tg, 1) == [Target(0, 0, 1, 1), Target(0, 0, 5, 2)]
    assert first_frames(tg, 2) == tg[:3]
    assert first_frames(tg, None) == tg
    assert first_frames(tg, 1, skip=1) == [Target(0, 2, 1, 1)]
    assert first_frames(tg, None, skip=3) == []


def test_markdown_names_the_lmo_objects() -> None:
    per = {"n_targets": 4, "ADD(-S)_0.1d": 0.5}
    scores = {
        "per_object": {"1": per, "10": {**per, "ADD(-S)_0.1d": 0.25}},
        "mean_over_objects": {"ADD(-S)_0.1d": 0.375},
        "bop19": {"AR": 0.4, "vsd_available": False},
        "detector": {
            "recall": 0.75,
            "false_positives_per_image": 0.5,
            "per_object": {"1": {"recall": 1.0}, "10": {"recall": 0.5}},
        },
    }
    md = markdown(
        {
            "split": "test",
            "frames": 8,
            "pipelines": {"lmo-rgb": {"pose_model": "lmo-kp2d", "scores": scores}},
        }
    )
    assert "| | ape | eggbox | mean |" in md
    assert "| instances | 4 | 4 | 8 |" in md
    assert "| lmo-rgb (lmo-kp2d): ADD(-S) < 0.1 d | 50.0 | 25.0 | 37.5 |" in md
    assert (
        "| lmo-rgb: detector recall (boxes of its poses, IoU >= 0.5) | 100.0 | 50.0 | 75.0 |" in md
    )
    assert "BOP19 AR (MSSD and MSPD only) 40.0" in md
    assert np.isclose(0.375, scores["mean_over_objects"]["ADD(-S)_0.1d"])
