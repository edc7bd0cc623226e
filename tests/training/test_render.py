"""The renderer's camera convention agrees with OpenCV's projection (training/render.py)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from training.lmo import camera_K, load_camera, load_mesh
from training.render import Draw, Light, projection_from_K, vertex_normals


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
