"""Writing synthetic frames as a BOP dataset; reading it back is ``service.eval.bop_io``'s job.

Layout (bop_toolkit ``docs/bop_datasets_format.md``)::

    DIR/models_eval/             models_info.json, obj_XXXXXX.ply (copied from the LM-O data)
    DIR/<split>/<scene_id:06d>/  scene_camera.json, scene_gt.json, scene_gt_info.json,
                                 rgb/<im_id:06d>.jpg, depth/<im_id:06d>.png (uint16, mm),
                                 mask_visib/<im_id:06d>_<gt_id:06d>.png

Poses map object to camera coordinates, ``x_cam = R x_obj + t`` with ``t`` in mm.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from training.lmo import lmo_dir

__all__ = ["Annotation", "SceneWriter", "bbox_of", "copy_models"]


@dataclass(frozen=True)
class Annotation:
    """One object instance of a frame: its pose (object -> camera, t in mm) and its masks,
    bool [H,W]: ``mask_full`` of the object rendered alone, ``mask_visib`` of its visible part."""

    obj_id: int
    R_cam_from_obj: np.ndarray
    t_cam_from_obj_mm: np.ndarray
    mask_full: np.ndarray
    mask_visib: np.ndarray


def bbox_of(mask: np.ndarray) -> tuple[int, int, int, int]:
    """(x, y, w, h) of a boolean mask; (-1, -1, 0, 0) when empty (BOP's convention)."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return (-1, -1, 0, 0)
    x0, y0 = int(xs.min()), int(ys.min())
    return (x0, y0, int(xs.max()) - x0 + 1, int(ys.max()) - y0 + 1)


class SceneWriter:
    """Writes the frames of one BOP scene folder; ``close`` writes its three JSON files."""

    def __init__(self, scene_dir: str | Path) -> None:
        self.dir = Path(scene_dir)
        for sub in ("rgb", "depth", "mask_visib"):
            (self.dir / sub).mkdir(parents=True, exist_ok=True)
        self.cams: dict[str, Any] = {}
        self.gts: dict[str, list[dict[str, Any]]] = {}
        self.infos: dict[str, list[dict[str, Any]]] = {}

    def add(
        self,
        im_id: int,
        rgb: np.ndarray,
        depth_mm: np.ndarray,
        K: np.ndarray,
        objects: list[Annotation],
        jpeg_quality: int,
    ) -> None:
        """One frame: uint8 [H,W,3] RGB, uint16 [H,W] depth (mm, 0 = missing), K [3,3]."""
        cv2.imwrite(
            str(self.dir / "rgb" / f"{im_id:06d}.jpg"),
            rgb[..., ::-1],
            [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality],
        )
        cv2.imwrite(str(self.dir / "depth" / f"{im_id:06d}.png"), depth_mm)
        valid = depth_mm > 0
        key = str(im_id)
        self.cams[key] = {"cam_K": K.reshape(-1).tolist(), "depth_scale": 1.0}
        self.gts[key], self.infos[key] = [], []
        for k, ob in enumerate(objects):
            cv2.imwrite(
                str(self.dir / "mask_visib" / f"{im_id:06d}_{k:06d}.png"),
                ob.mask_visib.astype(np.uint8) * 255,
            )
            n_all = int(ob.mask_full.sum())
            n_vis = int(ob.mask_visib.sum())
            self.gts[key].append(
                {
                    "cam_R_m2c": ob.R_cam_from_obj.reshape(-1).tolist(),
                    "cam_t_m2c": ob.t_cam_from_obj_mm.tolist(),
                    "obj_id": ob.obj_id,
                }
            )
            self.infos[key].append(
                {
                    "bbox_obj": list(bbox_of(ob.mask_full)),
                    "bbox_visib": list(bbox_of(ob.mask_visib)),
                    "px_count_all": n_all,
                    "px_count_visib": n_vis,
                    "px_count_valid": int((ob.mask_visib & valid).sum()),
                    "visib_fract": float(n_vis / n_all) if n_all else 0.0,
                }
            )

    def close(self) -> None:
        for name, obj in (
            ("scene_camera", self.cams),
            ("scene_gt", self.gts),
            ("scene_gt_info", self.infos),
        ):
            (self.dir / f"{name}.json").write_text(json.dumps(obj))


def copy_models(
    dataset_dir: str | Path, lmo_root: str | Path | None = None, sub: str = "models_eval"
) -> Path:
    """Copy the LM-O ``sub`` folder (models_info.json, meshes) into the dataset, once, so the
    dataset is a complete BOP dataset that ``sextant eval`` can score; returns the copy."""
    dst = Path(dataset_dir) / sub
    if not (dst / "models_info.json").is_file():
        shutil.copytree(
            lmo_dir(lmo_root) / sub, dst, dirs_exist_ok=True, copy_function=shutil.copyfile
        )
    return dst
