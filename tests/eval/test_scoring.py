"""End-to-end scoring on the synthetic BOP dataset: perfect and known-bad results."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from service.eval.bop_io import ResultRow, Target, open_dataset, targets_from_gt
from service.eval.errors import compute_errors
from service.eval.scoring import MSPD_THS_PX, MSSD_THS, score_errors
from service.geometry import metrics
from tests.eval.synthetic_bop import (
    DIAMETER,
    GTS,
    WIDTH,
    K,
    box_mesh,
    perfect_rows,
    rot,
)


def _score(root: Path, rows: list[ResultRow], targets: list[Target] | None = None) -> dict:
    ds = open_dataset(root)
    tg = targets if targets is not None else targets_from_gt(ds)
    return score_errors(compute_errors(ds, tg, rows), ds.models_info)


def test_perfect_results_score_100_percent(dataset: Path) -> None:
    s = _score(dataset, perfect_rows())
    assert s["counts"]["targets"] == 5  # the 0.05-visible instance is not required
    for key in ("AR", "AR_MSSD", "AR_MSPD", "AR_VSD"):
        assert s["bop19"][key] == pytest.approx(1.0)
    for row in s["per_object"].values():
        for key in (
            "ADD(-S)_0.1d",
            "ADD(-S)_AUC",
            "proj_5px",
            "5deg5cm",
            "det_precision",
            "det_recall",
        ):
            assert row[key] == pytest.approx(1.0), key
    assert s["detection"]["false_positives"] == 0
    json.dumps(s)  # JSON-ready


def _gt(scene: int, im: int, obj: int, idx: int = 0):
    return [g for g in GTS if (g.scene_id, g.im_id, g.obj_id) == (scene, im, obj)][idx]


def test_known_bad_results_score_hand_computed_recall(dataset: Path) -> None:
    v, _ = box_mesh()
    flip = np.diag([-1.0, -1.0, 1.0])
    a = _gt(1, 0, 1)  # shifted in x by s1
    b = _gt(1, 0, 2)  # symmetric object, estimate flipped about z: exact under its symmetry
    c = _gt(1, 1, 1, 0)  # valid instance, estimate shifted in z by s2
    c_low = _gt(1, 1, 1, 1)  # 0.05-visible instance: no target of its own (inst_count 1)
    d = _gt(2, 3, 1)  # rotated by 10 degrees about the camera z axis through its centre
    s1, s2, theta = 0.22 * DIAMETER, 0.07 * DIAMETER, 10.0
    rows = [
        ResultRow(1, 0, 1, 0.9, a.R, a.t + [s1, 0, 0]),
        ResultRow(1, 0, 1, 0.1, a.R, a.t),  # beyond inst_count = 1: ignored
        ResultRow(1, 0, 2, 0.8, b.R @ flip, b.t),
        ResultRow(1, 1, 1, 0.5, c.R, c.t + [0, 0, s2]),
        ResultRow(1, 1, 1, 0.4, c_low.R, c_low.t),  # beyond inst_count = 1: ignored
        # (1, 1, 2) gets no estimate at all.
        ResultRow(2, 3, 1, 0.7, rot("z", theta) @ d.R, d.t),
        ResultRow(2, 3, 2, 0.7, d.R, d.t),  # object 2 is not in that image: ignored
    ]
    s = _score(dataset, rows)
    assert s["counts"]["targets"] == 5
    assert s["counts"]["estimates"] == 4

    # MSSD by hand: a pure shift moves every point by its length; the rotation about the axis
    # through the centre moves a point at distance r from that axis by 2 r sin(theta / 2).
    r_max = np.linalg.norm((v @ d.R.T)[:, :2], axis=1).max()
    mssd_d = 2 * r_max * math.sin(math.radians(theta) / 2)
    mssd = [s1, 0.0, s2, mssd_d]
    expected = [sum(e < th * DIAMETER for e in mssd) / 5 for th in MSSD_THS]
    np.testing.assert_allclose(s["bop19"]["recalls"]["mssd"], expected)
    assert s["bop19"]["AR_MSSD"] == pytest.approx(np.mean(expected))
    # For s1 = 0.22 d: correct from th = 0.25 on (6 of 10); s2 = 0.07 d: from 0.1 on (9 of 10).
    assert sum(s1 < th * DIAMETER for th in MSSD_THS) == 6

    # MSPD: a shift in x by s1 moves a point at depth z by f s1 / z px; the largest at the
    # nearest corner. The z shift and the rotation use the metric itself.
    z_min = (v @ a.R.T + a.t)[:, 2].min()
    mspd = [
        200.0 * s1 / z_min,
        0.0,
        metrics.mspd(c.R, c.t + [0, 0, s2], c.R, c.t, v, K, [(np.eye(3), np.zeros(3))]),
        metrics.mspd(rot("z", theta) @ d.R, d.t, d.R, d.t, v, K, [(np.eye(3), np.zeros(3))]),
    ]
    scale = WIDTH / 640.0
    expected = [sum(e < th * scale for e in mspd) / 5 for th in MSPD_THS_PX]
    np.testing.assert_allclose(s["bop19"]["recalls"]["mspd"], expected)

    # Classic, object 1 (3 valid gts: a, c, d): ADD = s1 (> 0.1 d), s2 (< 0.1 d), and for d the
    # mean of 2 r_i sin(theta / 2) (< 0.1 d). 5 deg 5 cm: a (1.6 cm, 0 deg) and c, not d (10 deg).
    # 2D projection: a moves by about f s1 / z = 5.5 px (> 5); c and d by about 1 px.
    obj1 = s["per_object"]["1"]
    add_d = np.mean(2 * np.linalg.norm((v @ d.R.T)[:, :2], axis=1) * math.sin(math.radians(5)))
    assert add_d < 0.1 * DIAMETER < s1
    assert obj1["ADD(-S)_0.1d"] == pytest.approx(2 / 3)
    assert obj1["5deg5cm"] == pytest.approx(2 / 3)
    assert obj1["ADD(-S)_AUC"] == pytest.approx(metrics.auc_add([s1, s2, add_d]))
    proj = [
        metrics.projection_error_2d(a.R, a.t + [s1, 0, 0], a.R, a.t, v, K),
        metrics.projection_error_2d(c.R, c.t + [0, 0, s2], c.R, c.t, v, K),
        metrics.projection_error_2d(rot("z", theta) @ d.R, d.t, d.R, d.t, v, K),
    ]
    assert proj[0] > 5.0 > max(proj[1:])
    assert obj1["proj_5px"] == pytest.approx(2 / 3)
    # Object 2 (2 valid gts): the flip is exact under ADD-S / MSSD but 180 deg off.
    obj2 = s["per_object"]["2"]
    assert obj2["symmetric"] is True
    assert obj2["ADD(-S)_0.1d"] == pytest.approx(0.5)
    assert obj2["5deg5cm"] == 0.0
    assert obj2["AR_MSSD"] == pytest.approx(0.5)

    # Detection: the estimate beyond inst_count is neither a TP nor an FP.
    assert s["detection"]["false_positives"] == 0
    assert s["detection"]["true_positives"] == 4
    assert s["detection"]["recall"] == pytest.approx(4 / 5)


def test_vsd_of_a_shifted_estimate_is_partial(dataset: Path) -> None:
    a = _gt(1, 0, 1)
    rows = [ResultRow(1, 0, 1, 1.0, a.R, a.t + [0, 0, 0.2 * DIAMETER])]
    s = _score(dataset, rows, [Target(1, 0, 1, 1)])
    # A 0.2 d push in depth: correct for every tau > 0.2 (at most), never for tau <= 0.15.
    rec = np.array(s["bop19"]["recalls"]["vsd"]).reshape(10, 10)
    assert rec[:3].sum() == 0.0
    assert rec[-1, -1] == 1.0
    assert 0.0 < s["bop19"]["AR_VSD"] < 1.0


def test_targets_file_limits_what_is_scored(dataset: Path) -> None:
    targets = [Target(1, 0, 1, 1), Target(2, 3, 1, 1)]
    s = _score(dataset, perfect_rows(), targets)
    assert s["counts"]["targets"] == 2
    assert list(s["per_object"]) == ["1"]
    assert s["bop19"]["AR"] == pytest.approx(1.0)


def test_two_instances_best_score_first(dataset: Path) -> None:
    c = _gt(1, 1, 1, 0)
    # Two estimates of one instance: only one can match; both are kept (inst_count 2), and the
    # second gt (listed by the target although 0.05 visible) stays unfound.
    rows = [ResultRow(1, 1, 1, 0.9, c.R, c.t), ResultRow(1, 1, 1, 0.8, c.R, c.t + [1, 0, 0])]
    s = _score(dataset, rows, [Target(1, 1, 1, 2)])
    assert s["counts"]["targets"] == 2
    assert s["bop19"]["AR_MSSD"] == pytest.approx(0.5)
    assert s["detection"]["true_positives"] == 1
    assert s["detection"]["false_positives"] == 1
    assert s["per_object"]["1"]["det_precision"] == pytest.approx(0.5)


def test_a_listed_target_counts_whatever_its_visibility(dataset: Path) -> None:
    """bop_toolkit's BOP 2019 rule (visib_gt_min = -1): a target's inst_count most visible gts
    are valid, so a gt under 10% visible that the targets file asks for is required and can
    be matched (LM-O: 1,445 targets, not the 1,432 gts with visib_fract >= 0.1)."""
    c, c_low = _gt(1, 1, 1, 0), _gt(1, 1, 1, 1)
    assert c_low.visib < 0.1 <= c.visib
    both = [ResultRow(1, 1, 1, 0.9, c.R, c.t), ResultRow(1, 1, 1, 0.8, c_low.R, c_low.t)]
    s = _score(dataset, both, [Target(1, 1, 1, 2)])
    assert s["counts"]["targets"] == 2
    assert s["bop19"]["AR_MSSD"] == pytest.approx(1.0)
    assert s["per_object"]["1"]["ADD(-S)_0.1d"] == pytest.approx(1.0)
    assert s["detection"]["true_positives"] == 2
    # with inst_count 1 only the most visible gt is valid, and only the top estimate is kept
    low_first = [ResultRow(1, 1, 1, 0.9, c_low.R, c_low.t), ResultRow(1, 1, 1, 0.8, c.R, c.t)]
    s = _score(dataset, low_first, [Target(1, 1, 1, 1)])
    assert s["counts"]["targets"] == 1
    assert s["counts"]["estimates"] == 1
    assert s["bop19"]["AR_MSSD"] == 0.0
    assert s["detection"]["true_positives"] == 0


def test_without_depth_vsd_is_unavailable(dataset: Path, tmp_path: Path) -> None:
    ds = open_dataset(dataset)
    errs = compute_errors(ds, targets_from_gt(ds), perfect_rows(), with_vsd=False)
    s = score_errors(errs, ds.models_info)
    assert s["bop19"]["vsd_available"] is False
    assert s["bop19"]["AR_VSD"] is None
    assert s["bop19"]["AR"] == pytest.approx(1.0)


def test_add_is_split_by_visibility(dataset: Path) -> None:
    """The 0.05-visible gt of image (1, 1) is a target once the targets list two instances."""
    targets = [Target(1, 0, 1, 1), Target(1, 1, 1, 2), Target(1, 1, 2, 1)]
    s = _score(dataset, perfect_rows(), targets)
    assert s["by_visibility"]["visib<0.5"] == {"n_targets": 1, "ADD(-S)_0.1d": 1.0}
    assert s["by_visibility"]["visib>=0.5"] == {"n_targets": 3, "ADD(-S)_0.1d": 1.0}
    hidden = _gt(1, 1, 1, 1)
    rows = [
        r
        for r in perfect_rows()
        if not (r.im_id == 1 and r.obj_id == 1 and np.allclose(r.t_cam_from_obj_mm, hidden.t))
    ]
    s = _score(dataset, rows, targets)
    assert s["by_visibility"]["visib<0.5"]["ADD(-S)_0.1d"] == 0.0
    assert s["by_visibility"]["visib>=0.5"]["ADD(-S)_0.1d"] == 1.0
