"""The renderer's camera convention agrees with OpenCV's projection; the physically based mode
keeps its geometry and shades as it should (training/render.py)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from training import scene as sc
from training.lmo import camera_K, load_camera, load_mesh
from training.render import (
    Draw,
    Light,
    PbrLight,
    irradiance_map,
    projection_from_K,
    shadow_projection,
    vertex_normals,
)


def test_projection_matrix_maps_principal_point_to_centre_of_pixel() -> None:
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    P = projection_from_K(K, 640, 480, 0.1, 10.0)
    clip = P @ np.array([0.0, 0.0, 1.0, 1.0])
    ndc = clip[:3] / clip[3]
    # pixel centre u = 319.5 sits at NDC x = 2 (u + 0.5) / W - 1
    assert abs(ndc[0] - (2 * (319.5 + 0.5) / 640 - 1)) < 1e-6
    assert abs(ndc[1] - (2 * (239.5 + 0.5) / 480 - 1)) < 1e-6
    assert -1 < ndc[2] < 1


def test_vertex_normals_of_a_tetrahedron_point_outwards() -> None:
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], np.float32)
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    n = vertex_normals(pts, faces)
    assert n.dtype == np.float32 and np.allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.allclose(n[0], -np.ones(3) / np.sqrt(3), atol=1e-6)  # away from the centroid
    assert np.all(np.einsum("ij,ij->i", n, pts - pts.mean(0)) > 0)


def test_render_matches_cv2_project_points(egl_renderer_factory, lmo_dir: Path) -> None:
    K = camera_K(load_camera(lmo_dir))
    r = egl_renderer_factory(640, 480, K)
    mesh = load_mesh(1, lmo_dir)  # ape
    r.add_ply_mesh("ape", mesh)
    pts_mm = mesh.vertices_mm
    R = cv2.Rodrigues(np.array([2.0, 0.3, 0.1]))[0]
    t_m = np.array([0.04, -0.03, 0.6])
    rgb, depth_m, inst = r.render([Draw("ape", R, t_m, 1)], Light())
    mask = inst == 1
    assert mask.sum() > 1000
    uv, _ = cv2.projectPoints(pts_mm, cv2.Rodrigues(R)[0], t_m * 1000, K, None)
    uv = uv.reshape(-1, 2)
    ys, xs = np.nonzero(mask)
    # the silhouette's extent equals the projected vertices' extent to about a pixel
    assert abs(xs.min() - uv[:, 0].min()) < 1.5 and abs(xs.max() - uv[:, 0].max()) < 1.5
    assert abs(ys.min() - uv[:, 1].min()) < 1.5 and abs(ys.max() - uv[:, 1].max()) < 1.5
    # every projected vertex lands on (or next to) the silhouette
    ui = np.clip(np.round(uv).astype(int), 0, [639, 479])
    near = cv2.dilate(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    assert near[ui[:, 1], ui[:, 0]].mean() > 0.99
    # depth is metric camera z: nearest surface point's z
    z_pts = (pts_mm @ R.T)[:, 2] / 1000 + t_m[2]
    assert abs(depth_m[mask].min() - z_pts.min()) < 2e-3
    assert rgb[mask].mean() > 20 and rgb[~mask].max() == 0


def test_irradiance_of_a_uniform_environment_is_its_radiance() -> None:
    env = np.full((32, 64, 3), 0.25, np.float32)
    assert np.allclose(irradiance_map(env), 0.25, atol=2e-3)
    # a bright upper half lights upward normals (row 0) more than downward ones (last row)
    env[16:] = 0.0
    e = irradiance_map(env)
    assert e[0].mean() > 0.24 and e[-1].mean() < 0.01


def test_shadow_projection_encloses_the_casters() -> None:
    pts = np.random.default_rng(0).uniform(-0.2, 0.2, size=(50, 3)) + [0, 0, 0.8]
    VP, extent, depth_range = shadow_projection(np.array([0.3, 0.5, 1.0]), pts)
    clip = np.hstack([pts, np.ones((50, 1))]) @ VP.T
    assert np.allclose(clip[:, 3], 1.0)  # orthographic
    assert np.abs(clip[:, :3]).max() < 1.0
    assert 0.4 < extent < 0.8 and 0.3 < depth_range < 0.8


def _half_size_K(K: np.ndarray) -> np.ndarray:
    """K of the same camera at half the image size (pixel centres kept)."""
    K = K.astype(np.float64).copy()
    K[:2, :2] /= 2
    K[:2, 2] = (K[:2, 2] + 0.5) / 2 - 0.5
    return K


def _look_at(eye: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World (z up) -> OpenCV camera pose looking from eye at target."""
    fwd = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    R = np.stack([right, np.cross(fwd, right), fwd])
    return R, -R @ eye


def _table_scene(r, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A 1 m table (mesh "table") and a 6 cm box (mesh "box"); the camera 0.72 m away."""
    half = 0.5
    pts = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]])
    quad = np.array([[0, 1, 2], [0, 2, 3]])
    r.add_mesh("table", pts * 1000, quad, np.tile([0, 0, 1.0], (4, 1)), np.full((4, 3), 0.6))
    p, f, n = sc.primitive_mesh("box", np.full(3, 0.06))
    r.add_mesh("box", p * 1000, f, n, np.full_like(p, 0.5))
    return _look_at(np.array([0.0, -0.4, 0.6]), np.zeros(3))


def _pixel(K: np.ndarray, R: np.ndarray, t: np.ndarray, p_world: list[float]) -> tuple[int, int]:
    uvw = K @ (R @ np.asarray(p_world) + t)
    return int(round(uvw[1] / uvw[2])), int(round(uvw[0] / uvw[2]))


def test_pbr_keeps_depth_and_ids_and_shades_differently(
    egl_renderer_factory, lmo_dir: Path
) -> None:
    K = _half_size_K(camera_K(load_camera(lmo_dir)))
    r = egl_renderer_factory(320, 240, K)
    R, t = _table_scene(r, K)
    r.add_ply_mesh("ape", load_mesh(1, lmo_dir))
    draws = [
        Draw("table", R, t, 1, casts_shadow=False),
        Draw("ape", R, R @ [0.05, 0.0, 0.0] + t, 2, metallic=0.1),
        Draw("box", R, R @ [-0.05, 0.05, 0.03] + t, 3, color_gain=(0.9, 0.3, 0.2)),
    ]
    key = R @ np.array([0.4, 0.3, -1.0])
    rgb_p, depth_p, inst_p = r.render(draws, Light(direction_cam=key))
    env = np.random.default_rng(0).integers(0, 256, size=(32, 64, 3)).astype(np.uint8)
    light = PbrLight(key_dir_cam=key, env_rgb=env, env_from_cam=R.T)
    rgb, depth, inst = r.render(draws, light)
    assert np.array_equal(depth, depth_p) and np.array_equal(inst, inst_p)
    assert set(np.unique(inst)) == {0, 1, 2, 3}
    seen = inst > 0
    assert rgb[~seen].max() == 0
    assert np.all(rgb[seen].max(axis=1) > 0)  # no NaN (written as black) anywhere
    assert 20 < rgb[seen].mean() < 235
    assert np.abs(rgb.astype(int) - rgb_p)[seen].mean() > 5
    # without colour it is the geometry pass alone, the same as phong's
    _, depth_n, inst_n = r.render(draws, light, need_color=False)
    assert np.array_equal(depth_n, depth_p) and np.array_equal(inst_n, inst_p)


def test_rougher_material_gives_a_broader_dimmer_highlight(
    egl_renderer_factory, lmo_dir: Path
) -> None:
    K = _half_size_K(camera_K(load_camera(lmo_dir)))
    r = egl_renderer_factory(320, 240, K)
    p, f, n = sc.primitive_mesh("sphere", np.full(3, 0.1), segments=48)
    r.add_mesh("ball", p * 1000, f, n, np.full_like(p, 0.15))
    light = PbrLight(
        key_dir_cam=np.array([-0.3, 0.3, 1.0]),
        key_intensity=1.0,
        fill_intensity=0.0,
        env_intensity=0.0,
        shadows=False,
    )
    peaks = {}
    for rough in (0.15, 0.6):
        rgb, _, inst = r.render([Draw("ball", np.eye(3), [0, 0, 0.35], 1, roughness=rough)], light)
        lum = rgb[inst == 1].astype(float).mean(axis=1)
        peaks[rough] = (lum.max() - np.median(lum), (lum > np.median(lum) + 60).mean())
    (peak_s, area_s), (peak_r, _) = peaks[0.15], peaks[0.6]
    assert peak_s > 1.5 * peak_r  # the smooth highlight is much more peaked
    assert 0 < area_s < 0.1  # ... and small


def test_key_light_shadow_darkens_the_table(egl_renderer_factory, lmo_dir: Path) -> None:
    K = _half_size_K(camera_K(load_camera(lmo_dir)))
    r = egl_renderer_factory(320, 240, K)
    R, t = _table_scene(r, K)
    table = Draw("table", R, t, 1, casts_shadow=False)
    box = Draw("box", R, R @ [-0.05, 0.0, 0.12] + t, 2)  # floating; its shadow lands at x ~ 0.01
    light = PbrLight(key_dir_cam=R @ np.array([0.5, 0.0, -1.0]), fill_intensity=0.0)
    rgb0, _, inst0 = r.render([table], light)
    rgb1, _, inst1 = r.render([table, box], light)
    shade, lit = _pixel(K, R, t, [0.03, 0.0, 0.0]), _pixel(K, R, t, [0.15, 0.1, 0.0])
    assert inst0[shade] == inst1[shade] == 1  # the table is seen there in both renders
    assert rgb1[shade].mean() < 0.6 * rgb0[shade].mean()
    assert np.abs(rgb1[lit].astype(int) - rgb0[lit]).max() <= 1
    rgb2, _, _ = r.render([table, box], PbrLight(**{**light.__dict__, "shadows": False}))
    assert np.array_equal(rgb2[shade], rgb0[shade])
