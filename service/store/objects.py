"""Object sets: the objects a pipeline knows, with the geometry the solvers and metrics need."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from service.errors import ManifestError
from service.geometry.normals import estimate_normals
from service.geometry.transforms import box_keypoints_mm
from service.store.manifest import ObjectSetManifest, read_manifest


@dataclass(frozen=True)
class ObjectModel:
    """One object; all object-frame quantities in millimetres."""

    id: int
    name: str
    diameter_mm: float
    box_mm: dict[str, float]
    keypoints_mm: np.ndarray  # (K, 3) float64
    symmetries_discrete: tuple[np.ndarray, ...]  # each (4, 4), translation in mm
    symmetries_continuous: tuple[dict[str, list[float]], ...]
    pts_obj_mm: np.ndarray | None = field(default=None, repr=False)  # (P, 3) float64
    # unit normals of pts_obj_mm (P, 3) float64, estimated once at load for point-to-plane ICP
    normals_obj: np.ndarray | None = field(default=None, repr=False)
    max_instances: int | None = None  # how many can be in one image (None: any number)
    # category-level objects (any cup): the box side (0 x, 1 y, 2 z) whose length sets the
    # scale; None for an object known exactly (docs/model-contracts.md, "Category-level")
    scale_axis: int | None = None

    @property
    def box_size_mm(self) -> np.ndarray:
        """(3,) float64 side lengths of ``box_mm`` along x, y, z."""
        return np.array([self.box_mm[f"size_{a}"] for a in "xyz"], dtype=np.float64)

    @cached_property
    def cuboid_mm(self) -> np.ndarray:
        """(9, 3) float64 the 8 corners and the centre of ``box_mm`` (the drawn cuboid);
        read-only, shared by every pose of the object."""
        kp = box_keypoints_mm(self.box_mm)
        kp.setflags(write=False)
        return kp

    @property
    def symmetric(self) -> bool:
        return bool(self.symmetries_discrete or self.symmetries_continuous)

    def models_info(self) -> dict[str, object]:
        """The BOP ``models_info.json`` entry of this object."""
        info: dict[str, object] = {"diameter": self.diameter_mm, **self.box_mm}
        if self.symmetries_discrete:
            info["symmetries_discrete"] = [s.reshape(-1).tolist() for s in self.symmetries_discrete]
        if self.symmetries_continuous:
            info["symmetries_continuous"] = [dict(s) for s in self.symmetries_continuous]
        return info


@dataclass(frozen=True)
class ObjectSet:
    name: str
    objects: dict[int, ObjectModel]

    def resolve(self, wanted: list[str]) -> set[int]:
        """Ids for a list of ids or names; unknown ones raise ``ValueError`` naming them."""
        by_name = {o.name: o.id for o in self.objects.values()}
        ids: set[int] = set()
        unknown = []
        for w in wanted:
            w = w.strip()
            if w.isdigit() and int(w) in self.objects:
                ids.add(int(w))
            elif w in by_name:
                ids.add(by_name[w])
            else:
                unknown.append(w)
        if unknown:
            raise ValueError(f"unknown object(s) {', '.join(unknown)}; known: {', '.join(by_name)}")
        return ids


def load_object_set(folder: Path) -> ObjectSet:
    path = folder / "objects.json"
    manifest = read_manifest(path, ObjectSetManifest)
    objects: dict[int, ObjectModel] = {}
    for i, entry in enumerate(manifest.objects):
        if entry.id in objects:
            raise ManifestError(
                f"duplicate object id {entry.id}", path=str(path), field=f"objects[{i}].id"
            )
        pts = None
        if entry.points is not None:
            pts_path = folder / entry.points
            try:
                pts = np.load(pts_path, allow_pickle=False).astype(np.float64)
            except (OSError, ValueError) as exc:
                raise ManifestError(
                    f"cannot read point sample {pts_path} ({exc})",
                    path=str(path),
                    field=f"objects[{i}].points",
                ) from None
            if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 3:
                raise ManifestError(
                    f"point sample must be [P,3] with P >= 3, got {pts.shape}",
                    path=str(path),
                    field=f"objects[{i}].points",
                )
        objects[entry.id] = ObjectModel(
            id=entry.id,
            name=entry.name,
            diameter_mm=entry.diameter_mm,
            box_mm=dict(entry.box_mm),
            keypoints_mm=np.asarray(entry.keypoints_mm, dtype=np.float64),
            symmetries_discrete=tuple(
                np.asarray(s, dtype=np.float64).reshape(4, 4) for s in entry.symmetries_discrete
            ),
            symmetries_continuous=tuple(
                {"axis": list(s.axis), "offset": list(s.offset)}
                for s in entry.symmetries_continuous
            ),
            pts_obj_mm=pts,
            normals_obj=None if pts is None else estimate_normals(pts),
            max_instances=entry.max_instances,
            scale_axis=(
                "xyz".index(entry.category_level.scale_axis)
                if entry.category_level is not None
                else None
            ),
        )
    return ObjectSet(name=manifest.name, objects=objects)


def with_model_keypoints(
    objects: Mapping[int, ObjectModel],
    keypoints_mm: Mapping[int, Sequence[Sequence[float]]] | None,
) -> dict[int, ObjectModel]:
    """The objects as a pose model sees them: with the model's own keypoints (its manifest's
    ``keypoints_mm``, mm) in place of the object set's where it gives them."""
    if not keypoints_mm:
        return dict(objects)
    return {
        oid: replace(o, keypoints_mm=np.asarray(keypoints_mm[oid], dtype=np.float64))
        if oid in keypoints_mm
        else o
        for oid, o in objects.items()
    }
