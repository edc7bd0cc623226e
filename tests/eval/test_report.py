"""Tests of service.eval.report: the table, scores.json and the curve PNGs."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from service.eval.bop_io import open_dataset, targets_from_gt
from service.eval.errors import compute_errors
from service.eval.report import draw_curve, markdown_table, write_report
from service.eval.scoring import score_errors
from tests.eval.synthetic_bop import perfect_rows, write_dataset


@pytest.fixture(scope="module")
def scores(tmp_path_factory: pytest.TempPathFactory) -> dict:
    ds = open_dataset(write_dataset(tmp_path_factory.mktemp("bop")))
    return score_errors(
        compute_errors(ds, targets_from_gt(ds), perfect_rows(), with_vsd=False), ds.models_info
    )


def test_markdown_table_rows_and_mean(scores: dict) -> None:
    table = markdown_table(scores, names={1: "box"})
    lines = table.splitlines()
    assert lines[0].startswith("| object | targets | ADD(-S) 0.1d | ADD(-S) AUC |")
    assert "AR_VSD" not in lines[0]  # no VSD values: the column is left out
    assert lines[2].startswith("| 1 box | 3 | 100.0 |")
    assert lines[3].startswith("| 2 * | 2 |")
    assert lines[-1].startswith("| **mean** | 5 | 100.0")


def test_write_report_files(scores: dict, tmp_path: Path) -> None:
    paths = write_report(tmp_path, scores, title="t")
    assert json.loads(paths["scores"].read_text())["bop19"]["AR_MSSD"] == 1.0
    md = paths["report"].read_text()
    assert "AR (MSSD and MSPD only" in md and "curves/obj_000001.png" in md
    img = cv2.imread(str(tmp_path / "curves" / "obj_000002.png"))
    assert img is not None and img.shape == (360, 480, 3)


def test_draw_curve_draws_the_line() -> None:
    img = draw_curve([0.0, 50.0, 100.0], [0.0, 1.0, 1.0], "x")
    blue = np.all(img == (200, 80, 20), axis=2)
    assert blue.sum() > 100
