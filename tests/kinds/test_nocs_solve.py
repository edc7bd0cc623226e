"""The nocs kind's two solvers on exact maps: Umeyama onto depth, and PnP from RGB alone."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from service.errors import DegenerateInput
from service.kinds.crop import CropWindow, crop_window
from service.kinds.registry import pose_kind
from service.kinds.solve import CropContext, solve_nocs
from service.store.manifest import SolverSettings
from service.store.objects import ObjectModel

K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])
BOX = {"min_x": -40.0, "min_y": -30.0, "min_z": -25.0, "size_x": 80.0, "size_y": 70.0}
BOX |= {"size_z": 50.0}  # off-centre in y: the object's origin is not the box centre
R_TRUE = cv2.Rodrigues(np.array([0.3, -0.8, 0.5]))[0]
T_TRUE_MM = np.array([35.0, -20.0, 720.0])
M, S = 32, 128  # map cells, crop pixels


def _obj(box: dict[str, float] = BOX, scale_axis: int | None = None) -> ObjectModel:
    kp = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [0.0, 10.0, 0.0]])
    return ObjectModel(1, "box", 120.0, box, kp, (), (), scale_axis=scale_axis)


def _box_lo_hi(box: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    lo = np.array([box["min_x"], box["min_y"], box["min_z"]])
    return lo, lo + np.array([box["size_x"], box["size_y"], box["size_z"]])


def _exact_maps(
    window: CropWindow, box: dict[str, float]
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The NOCS map and mask a perfect model gives for a box seen at (R_TRUE, T_TRUE_MM): each
    cell's camera ray hits the box's surface (slab test) or misses it; and the depth image (mm)
    of those hits at the cells' pixels."""
    lo, hi = _box_lo_hi(box)
    centre, diag = (lo + hi) / 2, float(np.linalg.norm(hi - lo))
    j = np.arange(M)
    u, v = window.map_to_image_px(*np.meshgrid(j, j), M, S)
    rays = np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    origin = -R_TRUE.T @ T_TRUE_MM  # the camera centre in the object frame
    d = (R_TRUE.T @ rays).T
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - origin) / d, (hi - origin) / d
    t_near = np.nanmax(np.minimum(t1, t2), axis=1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = t_near < t_far
    p = origin + t_near[:, None] * d
    nocs = ((p - centre) / diag + 0.5).T.reshape(3, M, M)
    mask = hit.reshape(M, M).astype(np.float64)
    depth = np.zeros((480, 640), np.float32)
    z = t_near * rays[2]  # the ray's z is 1 per unit of t in the camera frame
    ui, vi = np.rint(u.ravel()).astype(int), np.rint(v.ravel()).astype(int)
    depth[vi[hit], ui[hit]] = z[hit]
    return {"nocs": np.where(mask > 0, nocs, 0.0), "mask": mask}, depth


def _window() -> CropWindow:
    lo, hi = _box_lo_hi(BOX)
    corners = np.array(
        [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    )
    uvw = (K @ (corners @ R_TRUE.T + T_TRUE_MM).T).T
    uv = uvw[:, :2] / uvw[:, 2:]
    return crop_window((*uv.min(axis=0), *uv.max(axis=0)), 1.2)


def _ctx(solver: str, depth: np.ndarray | None, **kw: object) -> CropContext:
    settings = SolverSettings(nocs_solver=solver, pnp_reprojection_px=2.0)  # type: ignore[arg-type]
    return CropContext(_window(), _obj(**kw), K, settings, S, depth_mm=depth)  # type: ignore[arg-type]


def test_pnp_recovers_the_pose_from_the_coordinates_alone() -> None:
    outputs, _ = _exact_maps(_window(), BOX)
    assert outputs["mask"].sum() > 200
    sol = solve_nocs(outputs, _ctx("pnp", None))
    assert sol.method == "nocs_pnp_ransac_lm" and sol.size_m is None
    assert np.allclose(sol.R_cam_from_obj, R_TRUE, atol=1e-6)
    assert np.allclose(sol.t_cam_from_obj_mm, T_TRUE_MM, atol=1e-3)
    assert sol.confidence == pytest.approx(1.0)
    assert sol.reprojection_error_px is not None and sol.reprojection_error_px < 1e-3


def test_pnp_ignores_the_depth_it_is_given() -> None:
    outputs, depth = _exact_maps(_window(), BOX)
    wrong_depth = depth * 1.5
    sol = solve_nocs(outputs, _ctx("pnp", wrong_depth))
    assert sol.method == "nocs_pnp_ransac_lm"
    assert np.allclose(sol.t_cam_from_obj_mm, T_TRUE_MM, atol=1e-3)


def test_auto_fits_the_depth_when_there_is_depth_and_solves_pnp_otherwise() -> None:
    outputs, depth = _exact_maps(_window(), BOX)
    with_depth = solve_nocs(outputs, _ctx("auto", depth))
    assert with_depth.method == "umeyama_ransac" and with_depth.size_m is not None
    assert np.allclose(with_depth.t_cam_from_obj_mm, T_TRUE_MM, atol=1.0)  # depth: 1 px rounding
    assert solve_nocs(outputs, _ctx("auto", None)).method == "nocs_pnp_ransac_lm"


def test_umeyama_without_depth_names_the_missing_depth() -> None:
    outputs, _ = _exact_maps(_window(), BOX)
    with pytest.raises(DegenerateInput, match="needs a depth image") as info:
        solve_nocs(outputs, _ctx("umeyama", None))
    assert info.value.field == "depth"


def test_an_empty_mask_gives_no_pose() -> None:
    outputs, _ = _exact_maps(_window(), BOX)
    outputs["mask"] = np.zeros_like(outputs["mask"])
    with pytest.raises(DegenerateInput, match="mask has 0 cells"):
        solve_nocs(outputs, _ctx("pnp", None))


def test_a_category_object_is_scaled_to_the_requested_size() -> None:
    """Without depth the scale is the request's: a box twice the typical one is twice as far
    along the same ray."""
    typical = {"min_x": -20.0, "min_y": -15.0, "min_z": -12.5}  # BOX halved, centred
    typical |= {"size_x": 40.0, "size_y": 30.0, "size_z": 25.0}
    centred = {"min_x": -40.0, "min_y": -30.0, "min_z": -25.0}  # the seen box: BOX, centred
    centred |= {"size_x": 80.0, "size_y": 60.0, "size_z": 50.0}
    outputs, _ = _exact_maps(_window(), centred)
    window = _window()
    settings = SolverSettings(nocs_solver="pnp", pnp_reprojection_px=2.0)
    base = CropContext(window, _obj(typical, scale_axis=1), K, settings, S)
    sized = CropContext(window, _obj(typical, scale_axis=1), K, settings, S, size_m=0.06)
    t_typical = solve_nocs(outputs, base).t_cam_from_obj_mm
    t_sized = solve_nocs(outputs, sized).t_cam_from_obj_mm
    assert np.allclose(t_sized, 2.0 * t_typical, rtol=1e-6)
    assert np.allclose(t_sized, T_TRUE_MM, atol=1e-2)


def test_the_pnp_setting_makes_depth_optional() -> None:
    nocs = pose_kind("nocs")
    assert nocs.needs_depth(SolverSettings())  # umeyama, the default
    assert not nocs.needs_depth(SolverSettings(nocs_solver="pnp"))
    assert not nocs.needs_depth(SolverSettings(nocs_solver="auto"))
    assert pose_kind("keypoints3d").needs_depth(SolverSettings(nocs_solver="pnp"))
    assert not pose_kind("keypoints2d").needs_depth(SolverSettings())
