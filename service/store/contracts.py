"""Per-kind tensor contracts (docs/model-contracts.md), checked against every manifest at load."""

from __future__ import annotations

from dataclasses import dataclass

from service.errors import ManifestError
from service.store.manifest import ModelManifest


@dataclass(frozen=True)
class Contract:
    inputs: dict[str, int]  # name -> rank
    outputs: dict[str, int]
    optional_outputs: dict[str, int]
    needs_depth: bool


CONTRACTS: dict[str, Contract] = {
    "yolov8": Contract({"images": 4}, {}, {}, needs_depth=False),
    "end2end": Contract({"images": 4}, {"boxes": 3, "scores": 2, "labels": 2}, {}, False),
    "keypoints2d": Contract({"image": 4}, {"keypoints": 4, "confidence": 3}, {}, False),
    "vectorfield": Contract({"image": 4}, {"mask": 4, "vectors": 5}, {}, False),
    "keypoints3d": Contract({"image": 4, "points": 3}, {"keypoints": 4}, {"confidence": 3}, True),
    "densepose": Contract(
        {"image": 4, "points": 3}, {"rotation": 4, "translation": 4, "confidence": 3}, {}, True
    ),
    "nocs": Contract({"image": 4}, {"nocs": 5, "mask": 4}, {}, True),
}


def check_contract(m: ModelManifest, *, path: str) -> None:
    """Names and ranks of the kind's tensors, the role, and the sizes the kind implies."""
    contract = CONTRACTS[m.kind]
    want_role = "detector" if m.kind in ("yolov8", "end2end") else "pose"
    if m.role != want_role:
        raise ManifestError(f"kind {m.kind!r} is a {want_role} kind", path=path, field="role")
    declared_in = {t.name: t for t in m.inputs}
    for name, rank in contract.inputs.items():
        spec = declared_in.get(name)
        if spec is None:
            raise ManifestError(f"kind {m.kind} needs an input {name!r}", path=path, field="inputs")
        if len(spec.shape) != rank:
            raise ManifestError(
                f"input {name!r} must have rank {rank}", path=path, field=f"inputs.{name}.shape"
            )
    extra = set(declared_in) - set(contract.inputs)
    if extra:
        raise ManifestError(
            f"kind {m.kind} takes no input(s) {', '.join(sorted(extra))}", path=path, field="inputs"
        )
    declared_out = {t.name: t for t in m.outputs}
    if m.kind == "yolov8":
        if len(m.outputs) != 1 or len(m.outputs[0].shape) != 3:
            raise ManifestError("yolov8 has one output [B, 4+C, A]", path=path, field="outputs")
        c = m.outputs[0].shape[1]
        if c != -1 and c != 4 + len(m.classes):
            raise ManifestError(
                f"output axis 1 is {c}, expected 4 + {len(m.classes)} classes",
                path=path,
                field="outputs[0].shape",
            )
    for name, rank in {**contract.outputs, **contract.optional_outputs}.items():
        spec = declared_out.get(name)
        if spec is None:
            if name in contract.outputs:
                raise ManifestError(
                    f"kind {m.kind} needs an output {name!r}", path=path, field="outputs"
                )
            continue
        if len(spec.shape) != rank:
            raise ManifestError(
                f"output {name!r} must have rank {rank}", path=path, field=f"outputs.{name}.shape"
            )
        if m.role == "pose" and spec.shape[1] not in (-1, 1, len(m.classes)):
            raise ManifestError(
                f"class axis of {name!r} must be 1 or {len(m.classes)}",
                path=path,
                field=f"outputs.{name}.shape",
            )
    image = declared_in.get("image") or declared_in.get("images")
    if image is not None:
        h, w = m.preprocess.input_size
        if (
            image.shape[1] not in (-1, 3)
            or image.shape[2] not in (-1, h)
            or image.shape[3]
            not in (
                -1,
                w,
            )
        ):
            raise ManifestError(
                f"image input must be [B,3,{h},{w}] to match preprocess.input_size",
                path=path,
                field="inputs.image.shape",
            )
    if contract.inputs.get("points") and m.preprocess.num_points < 1:
        raise ManifestError(
            f"kind {m.kind} takes depth points: set preprocess.num_points",
            path=path,
            field="preprocess.num_points",
        )
    if m.role == "pose" and m.preprocess.input_size[0] != m.preprocess.input_size[1]:
        raise ManifestError(
            "pose models take square crops: input_size must be [S, S]",
            path=path,
            field="preprocess.input_size",
        )


def keypoint_count(m: ModelManifest) -> int | None:
    """K declared by a keypoint kind's outputs, or None when dynamic / not a keypoint kind."""
    if m.kind in ("keypoints2d", "keypoints3d"):
        spec = m.output("keypoints")
        return spec.shape[2] if spec and spec.shape[2] > 0 else None
    if m.kind == "vectorfield":
        spec = m.output("vectors")
        return spec.shape[2] // 2 if spec and spec.shape[2] > 0 else None
    return None
