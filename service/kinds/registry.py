"""Every model kind, once: role, tensor contract, keypoint count, and the step reading its outputs.

The store checks manifests against a kind's ``contract`` (``service.store.contracts``), the
pipeline's batch functions call its ``decode`` (detectors) or ``solve`` (pose kinds), and the
runtime picks a batch function by its ``role``. Adding a kind is one record in ``KINDS`` (plus its
step, its fixture model and a row of the kinds table in docs/model-contracts.md).

Kind names are part of the store's public contract: manifests name them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import ClassVar, Literal

import numpy as np

from service.errors import ManifestError, StoreError
from service.kinds.detect import (
    DecodeParams,
    Detections,
    detections_from_end2end,
    detections_from_yolov8,
)
from service.kinds.solve import (
    CropContext,
    Solution,
    solve_densepose,
    solve_keypoints2d,
    solve_keypoints3d,
    solve_nocs,
    solve_vectorfield,
)
from service.kinds.ssd import detections_from_ssd
from service.store.manifest import ModelManifest, SolverSettings

Role = Literal["detector", "pose"]
DecodeStep = Callable[[dict[str, np.ndarray], DecodeParams], Detections]
SolveStep = Callable[[dict[str, np.ndarray], CropContext], Solution]
ManifestHook = Callable[[ModelManifest, str], None]  # (manifest, its path); raises ManifestError


@dataclass(frozen=True)
class Contract:
    """Names and ranks (batch axis included) of a kind's tensors."""

    inputs: Mapping[str, int]
    outputs: Mapping[str, int] = field(default_factory=dict)
    optional_outputs: Mapping[str, int] = field(default_factory=dict)
    # inputs a model may take; the pipeline feeds each one its model declares
    optional_inputs: Mapping[str, int] = field(default_factory=dict)
    # the kind has exactly one output, of this rank, under any name (yolov8's raw head)
    single_output_rank: int | None = None
    needs_depth: bool = False


@dataclass(frozen=True)
class KeypointAxis:
    """Where a manifest declares K: ``shape[axis] // per_keypoint`` of output ``output``."""

    output: str
    axis: int
    per_keypoint: int = 1

    def count(self, m: ModelManifest) -> int | None:
        """K, or None when the axis is dynamic."""
        spec = m.output(self.output)
        if spec is None or spec.shape[self.axis] <= 0:
            return None
        return spec.shape[self.axis] // self.per_keypoint


@dataclass(frozen=True, kw_only=True)
class Kind:
    """One model kind; ``check_manifest`` holds the checks only this kind needs."""

    role: ClassVar[Role]
    name: str
    contract: Contract
    keypoints: KeypointAxis | None = None
    check_manifest: ManifestHook | None = None


@dataclass(frozen=True, kw_only=True)
class DetectorKind(Kind):
    """Takes letterboxed images; ``decode`` turns one image's outputs into boxes."""

    role: ClassVar[Role] = "detector"
    decode: DecodeStep


@dataclass(frozen=True, kw_only=True)
class PoseKind(Kind):
    """Takes square crops (and depth points); ``solve`` turns one crop's outputs into a pose."""

    role: ClassVar[Role] = "pose"
    solve: SolveStep
    # solver settings under which the kind solves without depth although its contract names
    # depth (nocs solved by PnP)
    depth_optional: Callable[[SolverSettings], bool] | None = None

    def needs_depth(self, solver: SolverSettings) -> bool:
        """Whether a pipeline of this kind with ``solver`` settings needs a depth image."""
        optional = self.depth_optional is not None and self.depth_optional(solver)
        return self.contract.needs_depth and not optional


def _check_yolov8_head(m: ModelManifest, path: str) -> None:
    """Axis 1 of the raw head ``[B, 4 + C, A]`` holds 4 box numbers and one score per class."""
    c = m.outputs[0].shape[1]
    if c != -1 and c != 4 + len(m.classes):
        raise ManifestError(
            f"output axis 1 is {c}, expected 4 + {len(m.classes)} classes",
            path=path,
            field="outputs[0].shape",
        )


def _check_ssd_outputs(m: ModelManifest, path: str) -> None:
    """``box_deltas`` and ``anchors`` hold 4 numbers per anchor, ``class_logits`` one per class,
    and all three the same anchors."""
    shapes = {t.name: t.shape for t in m.outputs}
    want = {"box_deltas": 4, "anchors": 4, "class_logits": len(m.classes)}
    for name, last in want.items():
        if shapes[name][2] not in (-1, last):
            raise ManifestError(
                f"output {name!r} axis 2 is {shapes[name][2]}, expected {last}",
                path=path,
                field=f"outputs.{name}.shape",
            )
    anchors = {shapes[n][1] for n in want} - {-1}
    if len(anchors) > 1:
        raise ManifestError(
            f"box_deltas, class_logits and anchors disagree on the anchor count: {anchors}",
            path=path,
            field="outputs",
        )


_IMAGES = {"images": 4}
_CROP = {"image": 4}
_CROP_POINTS = {"image": 4, "points": 3}
_POINT_PIXELS = {"points_uv": 3}  # each point's pixel in the crop (pixel-wise fusion)

KINDS: Mapping[str, DetectorKind | PoseKind] = {
    k.name: k
    for k in (
        DetectorKind(
            name="yolov8",
            contract=Contract(_IMAGES, single_output_rank=3),
            decode=detections_from_yolov8,
            check_manifest=_check_yolov8_head,
        ),
        DetectorKind(
            name="end2end",
            contract=Contract(_IMAGES, {"boxes": 3, "scores": 2, "labels": 2}),
            decode=detections_from_end2end,
        ),
        DetectorKind(
            name="ssd",
            contract=Contract(_IMAGES, {"box_deltas": 3, "class_logits": 3, "anchors": 3}),
            decode=detections_from_ssd,
            check_manifest=_check_ssd_outputs,
        ),
        PoseKind(
            name="keypoints2d",
            contract=Contract(_CROP, {"keypoints": 4, "confidence": 3}),
            keypoints=KeypointAxis("keypoints", axis=2),
            solve=solve_keypoints2d,
        ),
        PoseKind(
            name="vectorfield",
            contract=Contract(_CROP, {"mask": 4, "vectors": 5}),
            keypoints=KeypointAxis("vectors", axis=2, per_keypoint=2),
            solve=solve_vectorfield,
        ),
        PoseKind(
            name="keypoints3d",
            contract=Contract(
                _CROP_POINTS,
                {"keypoints": 4},
                {"confidence": 3},
                optional_inputs=_POINT_PIXELS,
                needs_depth=True,
            ),
            keypoints=KeypointAxis("keypoints", axis=2),
            solve=solve_keypoints3d,
        ),
        PoseKind(
            name="densepose",
            contract=Contract(
                _CROP_POINTS,
                {"rotation": 4, "translation": 4, "confidence": 3},
                optional_inputs=_POINT_PIXELS,
                needs_depth=True,
            ),
            solve=solve_densepose,
        ),
        PoseKind(
            name="nocs",
            contract=Contract(_CROP, {"nocs": 5, "mask": 4}, needs_depth=True),
            solve=solve_nocs,
            depth_optional=lambda solver: solver.nocs_solver != "umeyama",
        ),
    )
}


def detector_kind(name: str) -> DetectorKind:
    """The detector kind ``name``; the store has checked every manifest's kind and role."""
    k = KINDS.get(name)
    if not isinstance(k, DetectorKind):
        raise StoreError(f"{name!r} is not a detector kind")
    return k


def pose_kind(name: str) -> PoseKind:
    """The pose kind ``name``; the store has checked every manifest's kind and role."""
    k = KINDS.get(name)
    if not isinstance(k, PoseKind):
        raise StoreError(f"{name!r} is not a pose kind")
    return k
