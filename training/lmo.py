"""The eight LM-O objects: ids, names, meshes, boxes and box keypoints (object frame, mm)."""

from __future__ import annotations

import json
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from training.ply import Mesh, read_ply


def _lmo_dir() -> Path:
    """$SEXTANT_LMO_DIR, else shared/data/lmo beside the repository, else /work/shared/data/lmo."""
    if os.environ.get("SEXTANT_LMO_DIR"):
        return Path(os.environ["SEXTANT_LMO_DIR"])
    beside = Path(__file__).resolve().parents[2] / "shared" / "data" / "lmo"
    return beside if beside.exists() else Path("/work/shared/data/lmo")


LMO_DIR = _lmo_dir()
OBJ_IDS: tuple[int, ...] = (1, 5, 6, 8, 9, 10, 11, 12)
OBJ_NAMES: dict[int, str] = {
    1: "ape", 5: "can", 6: "cat", 8: "driller", 9: "duck", 10: "eggbox", 11: "glue",
    12: "holepuncher",
}
NUM_CLASSES = len(OBJ_IDS)
NUM_KEYPOINTS = 9


def class_index(obj_id: int) -> int:
    """Class index (0..7) of an LM-O object id."""
    return OBJ_IDS.index(obj_id)


def load_camera(lmo_dir: Path = LMO_DIR) -> dict[str, float]:
    """camera.json of the real LM-O test images (fx, fy, cx, cy, width, height, depth_scale)."""
    return json.loads((lmo_dir / "camera.json").read_text())


def camera_K(cam: dict[str, float]) -> np.ndarray:
    """float64 [3,3] intrinsics from a camera dict."""
    return np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]], np.float64)


@lru_cache(maxsize=2)
def models_info(lmo_dir: Path = LMO_DIR, sub: str = "models") -> dict[int, dict]:
    """models_info.json keyed by integer object id."""
    raw = json.loads((lmo_dir / sub / "models_info.json").read_text())
    return {int(k): v for k, v in raw.items()}


@lru_cache(maxsize=32)
def load_mesh(obj_id: int, lmo_dir: Path = LMO_DIR, sub: str = "models") -> Mesh:
    """The object's mesh (mm, object frame)."""
    return read_ply(lmo_dir / sub / f"obj_{obj_id:06d}.ply")


def box_keypoints_mm(info: dict) -> np.ndarray:
    """float64 [9,3]: 8 BOP box corners (x slowest: (-,-,-), (-,-,+), (-,+,-), ...) + centre, mm."""
    lo = np.array([info["min_x"], info["min_y"], info["min_z"]], np.float64)
    size = np.array([info["size_x"], info["size_y"], info["size_z"]], np.float64)
    corners = []
    for ix in (0, 1):
        for iy in (0, 1):
            for iz in (0, 1):
                corners.append(lo + size * np.array([ix, iy, iz]))
    corners.append(lo + size / 2)
    return np.array(corners)


def all_keypoints_mm(lmo_dir: Path = LMO_DIR) -> np.ndarray:
    """float32 [8,9,3]: the box keypoints of every object, in class-index order, mm."""
    info = models_info(lmo_dir)
    return np.stack([box_keypoints_mm(info[o]) for o in OBJ_IDS]).astype(np.float32)


def symmetries(info: dict) -> tuple[list[list[float]], list[dict]]:
    """(symmetries_discrete, symmetries_continuous) as in models_info.json (empty when none)."""
    return list(info.get("symmetries_discrete", [])), list(info.get("symmetries_continuous", []))
