"""The eight LM-O objects: ids, names, camera, meshes and box keypoints (object frame, mm).

The LM-O data folder (BOP layout: ``camera.json``, ``models/``, ``models_eval/``) is an argument of
every loader; None means ``$SEXTANT_LMO_DIR``, else ``../shared/data/lmo`` relative to the
repository root. Meshes are read by the service's PLY reader (``service.eval.ply``).
"""

from __future__ import annotations

import argparse
import json
import os
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from service.eval.ply import PlyMesh, load_ply
from service.geometry.transforms import box_keypoints_mm

__all__ = [
    "OBJ_IDS",
    "OBJ_NAMES",
    "NUM_CLASSES",
    "NUM_KEYPOINTS",
    "lmo_dir",
    "class_index",
    "load_camera",
    "camera_K",
    "models_info",
    "load_mesh",
    "all_keypoints_mm",
    "fps_keypoints_mm",
    "farthest_points",
    "KEYPOINT_SETS",
    "symmetries",
]

REPO_DIR = Path(__file__).resolve().parents[1]
DEFAULT_LMO_DIR = REPO_DIR / ".." / "shared" / "data" / "lmo"
OBJ_IDS: tuple[int, ...] = (1, 5, 6, 8, 9, 10, 11, 12)
OBJ_NAMES: dict[int, str] = {
    1: "ape",
    5: "can",
    6: "cat",
    8: "driller",
    9: "duck",
    10: "eggbox",
    11: "glue",
    12: "holepuncher",
}
NUM_CLASSES = len(OBJ_IDS)
NUM_KEYPOINTS = 9


def lmo_dir(root: str | Path | None = None) -> Path:
    """The LM-O data folder: ``root``, else ``$SEXTANT_LMO_DIR``, else ``DEFAULT_LMO_DIR``."""
    if root is not None:
        return Path(root)
    env = os.environ.get("SEXTANT_LMO_DIR")
    return Path(env) if env else DEFAULT_LMO_DIR


def add_lmo_dir_arg(ap: argparse.ArgumentParser, what: str = "") -> None:
    """The ``--lmo-dir`` option of the training CLIs (``what``: what the CLI reads there)."""
    ap.add_argument(
        "--lmo-dir",
        default=None,
        help=f"LM-O data{what}; default $SEXTANT_LMO_DIR, else ../shared/data/lmo beside the "
        "repository",
    )


def _data_file(root: str | Path | None, rel: str) -> Path:
    path = lmo_dir(root) / rel
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: LM-O data not found (set SEXTANT_LMO_DIR or pass the LM-O folder)"
        )
    return path.resolve()


def class_index(obj_id: int) -> int:
    """Class index (0..7) of an LM-O object id."""
    return OBJ_IDS.index(obj_id)


def load_camera(root: str | Path | None = None) -> dict[str, float]:
    """camera.json of the real LM-O test images (fx, fy, cx, cy, width, height, depth_scale)."""
    cam: dict[str, float] = json.loads(_data_file(root, "camera.json").read_text())
    return cam


def camera_K(cam: dict[str, float]) -> np.ndarray:
    """float64 [3,3] intrinsics from a camera dict."""
    return np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]], np.float64)


@lru_cache(maxsize=8)
def _read_models_info(path: Path) -> dict[int, dict[str, Any]]:
    return {int(k): v for k, v in json.loads(path.read_text()).items()}


def models_info(root: str | Path | None = None, sub: str = "models") -> dict[int, dict[str, Any]]:
    """``<sub>/models_info.json`` keyed by integer object id (diameter, box, symmetries; mm)."""
    return _read_models_info(_data_file(root, f"{sub}/models_info.json"))


@lru_cache(maxsize=32)
def _read_mesh(path: Path) -> PlyMesh:
    return load_ply(path)


def load_mesh(obj_id: int, root: str | Path | None = None, sub: str = "models") -> PlyMesh:
    """The object's mesh from ``<sub>/obj_XXXXXX.ply`` (mm, object frame)."""
    return _read_mesh(_data_file(root, f"{sub}/obj_{obj_id:06d}.ply"))


def all_keypoints_mm(root: str | Path | None = None) -> np.ndarray:
    """float32 [8,9,3]: the box keypoints of every object, in class-index order, mm."""
    info = models_info(root)
    return np.stack([box_keypoints_mm(info[o]) for o in OBJ_IDS]).astype(np.float32)


def farthest_points(points: np.ndarray, start: np.ndarray, n: int) -> np.ndarray:
    """``n`` of ``points`` [N,3] by farthest-point sampling: each the point farthest from
    ``start`` [3] and the ones already taken (PVNet's keypoint choice). Deterministic."""
    if n > len(points):
        raise ValueError(f"{n} points asked of {len(points)}")
    nearest = np.linalg.norm(points - start, axis=1)
    picked = []
    for _ in range(n):
        i = int(np.argmax(nearest))
        picked.append(i)
        nearest = np.minimum(nearest, np.linalg.norm(points - points[i], axis=1))
    return points[picked]


@lru_cache(maxsize=4)
def _fps_keypoints(root: Path, n: int) -> np.ndarray:
    info = models_info(root)
    out = []
    for o in OBJ_IDS:
        centre = box_keypoints_mm(info[o])[-1]
        surface = farthest_points(load_mesh(o, root).vertices_mm, centre, n)
        out.append(np.vstack([surface, centre]))
    return np.stack(out).astype(np.float32)


def fps_keypoints_mm(root: str | Path | None = None, n: int = 8) -> np.ndarray:
    """float32 [8,n+1,3]: PVNet's keypoints of every object, in class-index order, mm: ``n``
    mesh vertices by farthest-point sampling from the box centre, then the box centre (the
    layout of the box keypoints, whose last is the centre too)."""
    return _fps_keypoints(lmo_dir(root).resolve(), n).copy()


# the keypoint sets a pose model can be trained to (``PoseSet(keypoints=...)``)
KEYPOINT_SETS = {"box": all_keypoints_mm, "fps": fps_keypoints_mm}


def symmetries(info: dict[str, Any]) -> tuple[list[list[float]], list[dict[str, Any]]]:
    """(symmetries_discrete, symmetries_continuous) as in models_info.json (empty when none)."""
    return list(info.get("symmetries_discrete", [])), list(info.get("symmetries_continuous", []))
