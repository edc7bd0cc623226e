"""Fixtures of the training tests. The only skips: the [train] extra's moderngl/glcontext, or no
headless EGL context (Mesa's libEGL) to render with; each says which."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from service.testing.stores import BOX_MM, DIAMETER_MM, OBJECT_ID, box_surface_points, build_store


@pytest.fixture(scope="session")
def egl_renderer_factory() -> Callable[[int, int, np.ndarray], Any]:
    """A callable making training.render.Renderer objects; skips when moderngl/EGL is missing."""
    reason = "needs the [train] extra (pip install -e '.[train]') for headless rendering"
    pytest.importorskip("moderngl", reason=f"moderngl not installed: {reason}")
    pytest.importorskip("glcontext", reason=f"glcontext not installed: {reason}")
    from training.render import Renderer

    def make(width: int, height: int, K: np.ndarray) -> Renderer:
        try:
            return Renderer(width, height, K)
        except Exception as exc:  # noqa: BLE001 - no EGL display/driver: skip, don't fail
            pytest.skip(
                f"no headless EGL context ({exc}); install Mesa's EGL: apt-get install libegl1 "
                "libegl-mesa0 libgl1 libgl1-mesa-dri"
            )

    return make


@pytest.fixture(scope="session")
def store_and_dataset(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The fixture store (graphs that encode a known pose; its keypoints2d,
    keypoints3d and vectorfield pipelines) and a one-frame BOP dataset of it (split ``test``)."""
    root = tmp_path_factory.mktemp("eval")
    sc = build_store(root / "store", kinds=("keypoints2d", "keypoints3d", "vectorfield"))
    models = root / "data" / "models_eval"
    models.mkdir(parents=True)
    info = {str(OBJECT_ID): {"diameter": DIAMETER_MM, **BOX_MM}}
    (models / "models_info.json").write_text(json.dumps(info))
    pts = box_surface_points(500, seed=3)
    ply = [
        "ply",
        "format ascii 1.0",
        f"element vertex {len(pts)}",
        "property float x",
        "property float y",
        "property float z",
        "element face 0",
        "property list uchar int vertex_indices",
        "end_header",
        *(f"{x:.4f} {y:.4f} {z:.4f}" for x, y, z in pts),
    ]
    (models / f"obj_{OBJECT_ID:06d}.ply").write_text("\n".join(ply) + "\n")
    scene = root / "data" / "test" / "000000"
    (scene / "rgb").mkdir(parents=True)
    (scene / "depth").mkdir()
    (scene / "rgb" / "000000.png").write_bytes(sc.rgb_png)
    (scene / "depth" / "000000.png").write_bytes(sc.depth_png)
    K = [sc.camera["fx"], 0, sc.camera["cx"], 0, sc.camera["fy"], sc.camera["cy"], 0, 0, 1]
    x1, y1, x2, y2 = (float(v) for v in sc.box_xyxy)
    files = {
        "scene_camera": {"0": {"cam_K": K, "depth_scale": 1.0}},
        "scene_gt": {
            "0": [
                {
                    "cam_R_m2c": sc.R_cam_from_obj.reshape(-1).tolist(),
                    "cam_t_m2c": sc.t_cam_from_obj_mm.tolist(),
                    "obj_id": OBJECT_ID,
                }
            ]
        },
        "scene_gt_info": {
            "0": [{"visib_fract": 1.0, "bbox_visib": [x1, y1, x2 - x1, y2 - y1]}],
        },
    }
    for name, obj in files.items():
        (scene / f"{name}.json").write_text(json.dumps(obj))
    return root / "store", root / "data"
