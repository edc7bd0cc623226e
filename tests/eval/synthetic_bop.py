"""A tiny BOP dataset written to a folder, with known poses, for the eval tests.

Objects: 1 = a 60 x 40 x 20 mm box declared without symmetry; 2 = the same box declared
180-degree symmetric about z (a discrete symmetry). Camera 128 x 96 px, f = 200 px.
Scenes (object id, visib_fract per gt):
- scene 1, image 0: obj 1 (1.0), obj 2 (1.0)
- scene 1, image 1: obj 1 (1.0), obj 1 (0.05: not required), obj 2 (0.8)
- scene 2, image 3: obj 1 (0.9)
Depth maps are rendered from the gt poses over a 1000 mm background plane, uint16 mm.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from service.eval.bop_io import ResultRow
from service.eval.render_depth import render_depth

WIDTH, HEIGHT = 128, 96
K = np.array([[200.0, 0.0, 64.0], [0.0, 200.0, 48.0], [0.0, 0.0, 1.0]])
HALF = np.array([30.0, 20.0, 10.0])
DIAMETER = float(2 * np.linalg.norm(HALF))
FLIP_Z = [-1, 0, 0, 0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]


def box_mesh() -> tuple[np.ndarray, np.ndarray]:
    """8 corners (x slowest) and 12 outward triangles of the box."""
    v = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * HALF
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = [[a, b, c] for a, b, c, d in quads] + [[a, c, d] for a, b, c, d in quads]
    return v.astype(float), np.array(f, dtype=np.int64)


def rot(ax: str, deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    if ax == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if ax == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@dataclass(frozen=True)
class Gt:
    scene_id: int
    im_id: int
    obj_id: int
    R: np.ndarray
    t: np.ndarray
    visib: float


GTS = [
    Gt(1, 0, 1, rot("x", 20) @ rot("y", 30), np.array([-60.0, 0.0, 600.0]), 1.0),
    Gt(1, 0, 2, rot("y", -25), np.array([70.0, 10.0, 650.0]), 1.0),
    Gt(1, 1, 1, rot("z", 40), np.array([-70.0, -30.0, 620.0]), 1.0),
    Gt(1, 1, 1, rot("x", -30), np.array([60.0, 40.0, 700.0]), 0.05),
    Gt(1, 1, 2, rot("x", 45) @ rot("z", 10), np.array([0.0, -40.0, 580.0]), 0.8),
    Gt(2, 3, 1, rot("y", 60), np.array([10.0, 5.0, 640.0]), 0.9),
]


def write_ply_binary(path: Path, v: np.ndarray, f: np.ndarray) -> None:
    head = (
        "ply\nformat binary_little_endian 1.0\ncomment synthetic box\n"
        f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    body = v.astype("<f4").tobytes()
    for tri in f:
        body += np.uint8(3).tobytes() + tri.astype("<i4").tobytes()
    path.write_bytes(head.encode() + body)


def write_dataset(root: Path) -> Path:
    """Write the dataset under ``root`` (returns root); split 'test', models in models_eval/."""
    v, f = box_mesh()
    models = root / "models_eval"
    models.mkdir(parents=True)
    info = {
        "1": {"diameter": DIAMETER},
        "2": {"diameter": DIAMETER, "symmetries_discrete": [FLIP_Z]},
    }
    for o in info.values():
        o.update(
            min_x=-HALF[0],
            min_y=-HALF[1],
            min_z=-HALF[2],
            size_x=2 * HALF[0],
            size_y=2 * HALF[1],
            size_z=2 * HALF[2],
        )
    (models / "models_info.json").write_text(json.dumps(info))
    for obj_id in (1, 2):
        write_ply_binary(models / f"obj_{obj_id:06d}.ply", v, f)
    images = sorted({(g.scene_id, g.im_id) for g in GTS})
    for scene_id in sorted({s for s, _ in images}):
        sd = root / "test" / f"{scene_id:06d}"
        (sd / "rgb").mkdir(parents=True)
        (sd / "depth").mkdir()
        cams, sgt, sinfo = {}, {}, {}
        for s, im in images:
            if s != scene_id:
                continue
            gts = [g for g in GTS if (g.scene_id, g.im_id) == (s, im)]
            cams[str(im)] = {"cam_K": K.reshape(-1).tolist(), "depth_scale": 1.0}
            sgt[str(im)] = [
                {
                    "cam_R_m2c": g.R.reshape(-1).tolist(),
                    "cam_t_m2c": g.t.tolist(),
                    "obj_id": g.obj_id,
                }
                for g in gts
            ]
            sinfo[str(im)] = [{"visib_fract": g.visib, "bbox_visib": [0, 0, 10, 10]} for g in gts]
            depth = np.full((HEIGHT, WIDTH), 1000.0)
            for g in gts:
                d = render_depth(v, f, K, g.R, g.t, WIDTH, HEIGHT).astype(np.float64)
                depth = np.where((d > 0) & (d < depth), d, depth)
            cv2.imwrite(str(sd / "depth" / f"{im:06d}.png"), np.round(depth).astype(np.uint16))
            rgb = np.full((HEIGHT, WIDTH, 3), 90 + 10 * im, np.uint8)
            cv2.imwrite(str(sd / "rgb" / f"{im:06d}.png"), rgb)
        (sd / "scene_camera.json").write_text(json.dumps(cams))
        (sd / "scene_gt.json").write_text(json.dumps(sgt))
        (sd / "scene_gt_info.json").write_text(json.dumps(sinfo))
    return root


def perfect_rows() -> list[ResultRow]:
    """One estimate per gt instance at its true pose (score 1)."""
    return [ResultRow(g.scene_id, g.im_id, g.obj_id, 1.0, g.R.copy(), g.t.copy(), 0.1) for g in GTS]
