"""training/diagnose.py: keypoint errors and ADD(-S) of a pose model on the true boxes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.eval.bop_io import GtInstance
from service.geometry.transforms import project_points
from service.store.objects import ObjectModel
from training.diagnose import diagnose, keypoint_errors_px

BOX = {"min_x": -10.0, "min_y": -20.0, "min_z": -5.0, "size_x": 20.0, "size_y": 40.0,
       "size_z": 10.0}  # fmt: skip
CORNERS = [[x, y, z] for x in (-10, 10) for y in (-20, 20) for z in (-5, 5)]
KP = np.array([*CORNERS, [0, 0, 0]], float)
K = np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]])


def _obj(symmetries: tuple[np.ndarray, ...] = ()) -> ObjectModel:
    return ObjectModel(1, "o", 50.0, BOX, KP, symmetries, ())


def test_keypoint_errors_take_the_nearer_of_the_set_and_its_symmetric_twin() -> None:
    gt = GtInstance(1, np.eye(3), np.array([0.0, 0.0, 500.0]))
    true_uv = project_points(KP, gt.R_cam_from_obj, gt.t_cam_from_obj_mm, K)
    shifted = true_uv + [3.0, 4.0]
    np.testing.assert_allclose(keypoint_errors_px(shifted, _obj(), gt, K), 5.0)
    # a half turn about z maps the set onto itself in another order: only with the symmetry
    # is the reordered prediction right
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])
    turned = project_points(KP @ flip[:3, :3].T, gt.R_cam_from_obj, gt.t_cam_from_obj_mm, K)
    assert keypoint_errors_px(turned, _obj(), gt, K).max() > 10.0
    np.testing.assert_allclose(keypoint_errors_px(turned, _obj((flip,)), gt, K), 0.0, atol=1e-9)


@pytest.mark.parametrize("pipeline", ["test-keypoints2d", "test-vectorfield"])
def test_the_fixture_models_are_exact_on_the_true_box(
    store_and_dataset: tuple[Path, Path], pipeline: str
) -> None:
    store, data = store_and_dataset
    r = diagnose(store, pipeline, data, "test", frames=5)
    assert r["images"] == 1 and r["instances"] == r["voted"] == 1
    # the fixture's graphs encode the pose up to the crop's float32 and the voting's map grid
    assert r["mean_error_median_px"] < 1.0 and r["add_found_pct"] == 100.0
    oracle = diagnose(store, pipeline, data, "test", frames=5, oracle=True)
    assert set(oracle["oracle"]) == {"1", "2", "3", "5", "8"}


def test_other_kinds_are_refused(store_and_dataset: tuple[Path, Path]) -> None:
    store, data = store_and_dataset
    with pytest.raises(SystemExit, match="keypoints3d pipeline"):
        diagnose(store, "test-keypoints3d", data, "test", frames=1)
