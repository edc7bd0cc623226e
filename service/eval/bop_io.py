"""Reading BOP datasets, test targets and BOP results CSV files.

Layout (bop_toolkit ``docs/bop_datasets_format.md``)::

    DIR/models_eval/ or DIR/models/   models_info.json, obj_XXXXXX.ply   (mm)
    DIR/<split>/<scene_id:06d>/       scene_camera.json, scene_gt.json, scene_gt_info.json,
                                      rgb/<im_id:06d>.png|jpg, depth/<im_id:06d>.png (uint16),
                                      mask_visib/<im_id:06d>_<gt_id:06d>.png

``DIR`` may also be a split folder itself (holding the scene folders); models are then looked up
in ``DIR`` and its parent. Poses are ``x_cam = R x_model + t`` with ``t`` in mm; a depth PNG times
the image's ``depth_scale`` is depth in mm.

Results CSV (BOP 2019): header ``scene_id,im_id,obj_id,score,R,t,time``; ``R`` is 9 space-separated
numbers (row-major), ``t`` 3 numbers in mm, ``time`` seconds for the whole image (-1 if unknown).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from service.errors import InputError
from service.eval.ply import PlyMesh, load_ply

__all__ = [
    "GtInstance",
    "Target",
    "ResultRow",
    "BopDataset",
    "open_dataset",
    "load_targets",
    "targets_from_gt",
    "read_results_csv",
    "write_results_csv",
    "load_ply",
    "PlyMesh",
]

RESULTS_HEADER = ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]


@dataclass(frozen=True)
class GtInstance:
    """One ground-truth instance: ``R_cam_from_obj`` (3, 3), ``t_cam_from_obj_mm`` (3,), and from
    scene_gt_info ``visib_fract`` (1.0 when unknown), ``bbox_visib`` (x, y, w, h px or None) and
    ``px_count_visib`` (visible pixels, None when unknown)."""

    obj_id: int
    R_cam_from_obj: NDArray[np.float64]
    t_cam_from_obj_mm: NDArray[np.float64]
    visib_fract: float = 1.0
    bbox_visib: tuple[float, float, float, float] | None = None
    px_count_visib: int | None = None


@dataclass(frozen=True)
class Target:
    """A BOP 2019 test target: find ``inst_count`` instances of ``obj_id`` in one image."""

    scene_id: int
    im_id: int
    obj_id: int
    inst_count: int


@dataclass(frozen=True)
class ResultRow:
    """One pose estimate of a BOP results file (``t_cam_from_obj_mm`` in mm, time in s)."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R_cam_from_obj: NDArray[np.float64]
    t_cam_from_obj_mm: NDArray[np.float64]
    time_s: float = -1.0


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: cannot read JSON ({exc})") from exc


def _is_scene_dir(p: Path) -> bool:
    return p.is_dir() and p.name.isdigit() and (p / "scene_gt.json").exists()


@dataclass
class BopDataset:
    """A BOP dataset split on disk; the JSON files are read once and kept."""

    root: Path
    split_dir: Path
    models_dir: Path
    _cache: dict[tuple[str, int], Any] = field(default_factory=dict, repr=False)

    @cached_property
    def models_info(self) -> dict[int, dict[str, Any]]:
        """``models_info.json`` keyed by integer object id (diameter etc. in mm)."""
        raw = _read_json(self.models_dir / "models_info.json")
        return {int(k): v for k, v in raw.items()}

    @cached_property
    def scene_ids(self) -> list[int]:
        return sorted(int(p.name) for p in self.split_dir.iterdir() if _is_scene_dir(p))

    def scene_dir(self, scene_id: int) -> Path:
        return self.split_dir / f"{scene_id:06d}"

    def _scene_json(self, name: str, scene_id: int) -> dict[int, Any]:
        key = (name, scene_id)
        if key not in self._cache:
            path = self.scene_dir(scene_id) / f"{name}.json"
            self._cache[key] = (
                {int(k): v for k, v in _read_json(path).items()} if path.exists() else {}
            )
        return self._cache[key]

    def image_ids(self, scene_id: int) -> list[int]:
        return sorted(self._scene_json("scene_gt", scene_id))

    def camera(self, scene_id: int, im_id: int) -> dict[str, float]:
        """``{fx, fy, cx, cy, depth_scale}`` of one image (depth_scale: PNG value -> mm)."""
        cams = self._scene_json("scene_camera", scene_id)
        if im_id not in cams:
            raise InputError(f"scene {scene_id} image {im_id}: no entry in scene_camera.json")
        c = cams[im_id]
        K = np.asarray(c["cam_K"], dtype=np.float64).reshape(3, 3)
        return {
            "fx": float(K[0, 0]),
            "fy": float(K[1, 1]),
            "cx": float(K[0, 2]),
            "cy": float(K[1, 2]),
            "depth_scale": float(c.get("depth_scale", 1.0)),
        }

    def K(self, scene_id: int, im_id: int) -> NDArray[np.float64]:
        c = self.camera(scene_id, im_id)
        return np.array([[c["fx"], 0.0, c["cx"]], [0.0, c["fy"], c["cy"]], [0.0, 0.0, 1.0]])

    def gt(self, scene_id: int, im_id: int) -> list[GtInstance]:
        """Ground-truth instances of one image, in scene_gt.json order (the BOP gt_id)."""
        gts = self._scene_json("scene_gt", scene_id).get(im_id, [])
        infos = self._scene_json("scene_gt_info", scene_id).get(im_id, [])
        out = []
        for i, g in enumerate(gts):
            info = infos[i] if i < len(infos) else {}
            bbox = info.get("bbox_visib")
            box = (float(bbox[0]), float(bbox[1]), float(bbox[2]), float(bbox[3])) if bbox else None
            out.append(
                GtInstance(
                    obj_id=int(g["obj_id"]),
                    R_cam_from_obj=np.asarray(g["cam_R_m2c"], dtype=np.float64).reshape(3, 3),
                    t_cam_from_obj_mm=np.asarray(g["cam_t_m2c"], dtype=np.float64).reshape(3),
                    visib_fract=float(info.get("visib_fract", 1.0)),
                    bbox_visib=box,
                    px_count_visib=(
                        int(info["px_count_visib"]) if "px_count_visib" in info else None
                    ),
                )
            )
        return out

    def rgb_path(self, scene_id: int, im_id: int) -> Path:
        d = self.scene_dir(scene_id)
        for sub, ext in (("rgb", "png"), ("rgb", "jpg"), ("gray", "tif"), ("gray", "png")):
            p = d / sub / f"{im_id:06d}.{ext}"
            if p.exists():
                return p
        raise InputError(f"scene {scene_id} image {im_id}: no rgb/{im_id:06d}.png or .jpg")

    def mask_visib_path(self, scene_id: int, im_id: int, gt_id: int) -> Path:
        """The visible-mask PNG of gt instance ``gt_id`` (its index in scene_gt.json)."""
        return self.scene_dir(scene_id) / "mask_visib" / f"{im_id:06d}_{gt_id:06d}.png"

    def depth_path(self, scene_id: int, im_id: int) -> Path | None:
        p = self.scene_dir(scene_id) / "depth" / f"{im_id:06d}.png"
        return p if p.exists() else None

    def depth_mm(self, scene_id: int, im_id: int) -> NDArray[np.float64] | None:
        """The image's depth in mm (H, W) float64, 0 = missing; None without a depth file."""
        p = self.depth_path(scene_id, im_id)
        if p is None:
            return None
        raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if raw is None or raw.ndim != 2:
            raise InputError(f"{p}: not a single-channel depth PNG")
        return raw.astype(np.float64) * self.camera(scene_id, im_id)["depth_scale"]

    def image_size(self, scene_id: int, im_id: int) -> tuple[int, int]:
        """(width, height) px, read from the image header."""
        img = cv2.imread(str(self.rgb_path(scene_id, im_id)), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputError(f"scene {scene_id} image {im_id}: unreadable image")
        return int(img.shape[1]), int(img.shape[0])

    def model(self, obj_id: int) -> PlyMesh:
        key = ("model", obj_id)
        if key not in self._cache:
            self._cache[key] = load_ply(self.models_dir / f"obj_{obj_id:06d}.ply")
        return self._cache[key]


def open_dataset(dataset_dir: str | Path, split: str = "test") -> BopDataset:
    """Locate the split folder and the models folder (models_eval preferred) of a BOP dataset."""
    root = Path(dataset_dir)
    if not root.is_dir():
        raise InputError(f"{root}: dataset folder not found")
    if (root / split).is_dir():
        split_dir = root / split
    elif any(_is_scene_dir(p) for p in root.iterdir()):
        split_dir = root
    else:
        raise InputError(f"{root}: neither {split}/ nor scene folders (NNNNNN/scene_gt.json)")
    for base in (root, root.parent):
        for name in ("models_eval", "models"):
            if (base / name / "models_info.json").exists():
                return BopDataset(root=root, split_dir=split_dir, models_dir=base / name)
    raise InputError(f"{root}: no models_eval/ or models/ with models_info.json")


def load_targets(path: str | Path) -> list[Target]:
    """A BOP 2019 targets file: a JSON list of ``{scene_id, im_id, obj_id, inst_count}``."""
    raw = _read_json(Path(path))
    try:
        return [
            Target(int(t["scene_id"]), int(t["im_id"]), int(t["obj_id"]), int(t["inst_count"]))
            for t in raw
        ]
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: not a BOP targets list ({exc})") from exc


def targets_from_gt(ds: BopDataset, visib_min: float = 0.1) -> list[Target]:
    """One target per (image, object) counting its gt instances with ``visib_fract >=
    visib_min``, as the BOP 2019 targets files were made; objects with none are no target."""
    out: list[Target] = []
    for scene_id in ds.scene_ids:
        for im_id in ds.image_ids(scene_id):
            counts: dict[int, int] = {}
            for g in ds.gt(scene_id, im_id):
                if g.visib_fract >= visib_min:
                    counts[g.obj_id] = counts.get(g.obj_id, 0) + 1
            out.extend(Target(scene_id, im_id, o, n) for o, n in sorted(counts.items()))
    return out


def _floats(text: str, n: int, what: str, line: int) -> NDArray[np.float64]:
    try:
        vals = np.array([float(x) for x in text.split()], dtype=np.float64)
    except ValueError as exc:
        raise InputError(f"results line {line}: {what} is not numeric") from exc
    if vals.size != n:
        raise InputError(f"results line {line}: {what} needs {n} numbers, got {vals.size}")
    return vals


def read_results_csv(path: str | Path) -> list[ResultRow]:
    """Read a BOP 2019 results CSV (the header line is required)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"{path}: cannot read results ({exc})") from exc
    reader = csv.reader(text.splitlines())
    header = next(reader, None)
    if header is None or [h.strip() for h in header] != RESULTS_HEADER:
        raise InputError(f"{path}: header must be {','.join(RESULTS_HEADER)}")
    rows = []
    for i, rec in enumerate(reader, start=2):
        if not rec:
            continue
        if len(rec) != 7:
            raise InputError(f"{path}: line {i} has {len(rec)} fields, expected 7")
        try:
            scene_id, im_id, obj_id = int(rec[0]), int(rec[1]), int(rec[2])
            score, time_s = float(rec[3]), float(rec[6])
        except ValueError as exc:
            raise InputError(f"{path}: line {i}: {exc}") from exc
        rows.append(
            ResultRow(
                scene_id,
                im_id,
                obj_id,
                score,
                _floats(rec[4], 9, "R", i).reshape(3, 3),
                _floats(rec[5], 3, "t", i),
                time_s,
            )
        )
    return rows


def write_results_csv(path: str | Path, rows: Iterable[ResultRow]) -> None:
    """Write a BOP 2019 results CSV; numbers use Python's shortest round-trip repr."""
    lines = [",".join(RESULTS_HEADER)]
    for r in rows:
        R = " ".join(repr(float(x)) for x in np.asarray(r.R_cam_from_obj).reshape(9))
        t = " ".join(repr(float(x)) for x in np.asarray(r.t_cam_from_obj_mm).reshape(3))
        lines.append(
            f"{r.scene_id},{r.im_id},{r.obj_id},{float(r.score)!r},{R},{t},{float(r.time_s)!r}"
        )
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text("\n".join(lines) + "\n")
