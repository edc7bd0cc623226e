"""``vectorfield`` outputs at the crop's size and at a coarser stride solve to the same pose."""

from __future__ import annotations

import numpy as np
import pytest

from service.errors import InferenceError
from service.geometry.transforms import box_keypoints_mm, project_points
from service.kinds.solve import CropContext, solve_vectorfield
from service.pipeline.preprocess import crop_window
from service.store.manifest import SolverSettings
from service.store.objects import ObjectModel
from service.testing.stores import BOX_MM, DIAMETER_MM, R_TRUE, T_TRUE_MM, K, detection_box

S = 128


def _context() -> CropContext:
    obj = ObjectModel(7, "box", DIAMETER_MM, BOX_MM, box_keypoints_mm(BOX_MM), (), ())
    window = crop_window(detection_box()[1], 1.2)
    return CropContext(window, obj, K, SolverSettings(), S)


def _field(ctx: CropContext, m: int) -> dict[str, np.ndarray]:
    """The exact field on an m x m map: cell j's centre is crop pixel (j + 0.5) * S/m - 0.5."""
    uv = project_points(ctx.obj.keypoints_mm, R_TRUE, T_TRUE_MM, K)
    kp_crop_px = ctx.window.to_crop_norm(uv) * S
    centres = (np.arange(m) + 0.5) * (S / m) - 0.5
    xx, yy = np.meshgrid(centres, centres)
    vec = np.zeros((2 * len(uv), m, m), np.float32)
    for i, (x, y) in enumerate(kp_crop_px):
        dx, dy = x - xx, y - yy
        n = np.maximum(np.hypot(dx, dy), 1e-6)
        vec[2 * i], vec[2 * i + 1] = dx / n, dy / n
    centre = kp_crop_px[-1]
    mask = (np.hypot(xx - centre[0], yy - centre[1]) <= S / 5).astype(np.float32)
    return {"mask": mask, "vectors": vec}


@pytest.mark.parametrize("m", [S, S // 4])
def test_fine_and_coarse_maps_give_the_true_pose(m: int) -> None:
    ctx = _context()
    sol = solve_vectorfield(_field(ctx, m), ctx)
    assert np.allclose(sol.t_cam_from_obj_mm, T_TRUE_MM, atol=1.0)
    angle = np.degrees(np.arccos(np.clip((np.trace(sol.R_cam_from_obj.T @ R_TRUE) - 1) / 2, -1, 1)))
    assert angle < 0.2


def test_a_map_that_does_not_divide_the_crop_is_refused() -> None:
    ctx = _context()
    with pytest.raises(InferenceError, match="divide"):
        solve_vectorfield(_field(ctx, 48), ctx)
