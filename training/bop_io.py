"""Reading and writing BOP-format scenes (scene_camera.json, scene_gt.json, scene_gt_info.json)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np


@dataclass(frozen=True)
class Instance:
    """One annotated object instance of a frame (pose object -> camera, t in mm)."""

    obj_id: int
    R_cam_from_obj: np.ndarray
    t_cam_from_obj_mm: np.ndarray
    bbox_obj: tuple[int, int, int, int]
    bbox_visib: tuple[int, int, int, int]
    visib_fract: float
    px_count_visib: int
    mask_path: Path


@dataclass(frozen=True)
class Frame:
    """One BOP frame: image paths, intrinsics K [3,3], depth scale (mm per unit), instances."""

    scene_id: int
    im_id: int
    rgb_path: Path
    depth_path: Path
    K: np.ndarray
    depth_scale: float
    instances: list[Instance]


def write_json(path: Path, obj: object) -> None:
    """Write compact JSON."""
    path.write_text(json.dumps(obj))


def bbox_of(mask: np.ndarray) -> tuple[int, int, int, int]:
    """(x, y, w, h) of a boolean mask; (-1, -1, 0, 0) when empty (BOP's convention)."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return (-1, -1, 0, 0)
    x0, y0 = int(xs.min()), int(ys.min())
    return (x0, y0, int(xs.max()) - x0 + 1, int(ys.max()) - y0 + 1)


def load_split(split_dir: str | Path) -> list[Frame]:
    """All frames of a BOP split directory (DIR/<split>), sorted by scene and image id."""
    split_dir = Path(split_dir)
    frames: list[Frame] = []
    for scene_dir in sorted(p for p in split_dir.iterdir() if p.is_dir()):
        cams = json.loads((scene_dir / "scene_camera.json").read_text())
        gts = json.loads((scene_dir / "scene_gt.json").read_text())
        infos = json.loads((scene_dir / "scene_gt_info.json").read_text())
        for im_key in sorted(cams, key=int):
            im_id = int(im_key)
            rgb = scene_dir / "rgb" / f"{im_id:06d}.jpg"
            if not rgb.exists():
                rgb = scene_dir / "rgb" / f"{im_id:06d}.png"
            insts = []
            for k, (gt, info) in enumerate(zip(gts[im_key], infos[im_key], strict=True)):
                insts.append(Instance(
                    obj_id=int(gt["obj_id"]),
                    R_cam_from_obj=np.array(gt["cam_R_m2c"], np.float64).reshape(3, 3),
                    t_cam_from_obj_mm=np.array(gt["cam_t_m2c"], np.float64).reshape(3),
                    bbox_obj=tuple(info["bbox_obj"]), bbox_visib=tuple(info["bbox_visib"]),
                    visib_fract=float(info["visib_fract"]),
                    px_count_visib=int(info["px_count_visib"]),
                    mask_path=scene_dir / "mask_visib" / f"{im_id:06d}_{k:06d}.png"))
            frames.append(Frame(
                scene_id=int(scene_dir.name), im_id=im_id, rgb_path=rgb,
                depth_path=scene_dir / "depth" / f"{im_id:06d}.png",
                K=np.array(cams[im_key]["cam_K"], np.float64).reshape(3, 3),
                depth_scale=float(cams[im_key]["depth_scale"]), instances=insts))
    return frames


def read_rgb(frame: Frame) -> np.ndarray:
    """uint8 [H,W,3] RGB."""
    bgr = cv2.imread(str(frame.rgb_path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise FileNotFoundError(frame.rgb_path)
    return bgr[..., ::-1].copy()


def read_depth_mm(frame: Frame) -> np.ndarray:
    """float32 [H,W] depth in mm (0 = missing)."""
    d = cv2.imread(str(frame.depth_path), cv2.IMREAD_UNCHANGED)
    if d is None:
        raise FileNotFoundError(frame.depth_path)
    return d.astype(np.float32) * frame.depth_scale
