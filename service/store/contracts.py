"""Manifests checked against their kind's record (``service.kinds.registry``) at load."""

from __future__ import annotations

from service.errors import ManifestError
from service.kinds.registry import KINDS, Contract, DetectorKind, PoseKind
from service.store.manifest import ModelManifest


def _kind(m: ModelManifest, path: str) -> DetectorKind | PoseKind:
    kind = KINDS.get(m.kind)
    if kind is None:
        raise ManifestError(
            f"unknown kind {m.kind!r}; known: {', '.join(KINDS)}", path=path, field="kind"
        )
    if m.role != kind.role:
        raise ManifestError(f"kind {m.kind!r} is a {kind.role} kind", path=path, field="role")
    return kind


def _check_inputs(m: ModelManifest, contract: Contract, path: str) -> None:
    declared = {t.name: t for t in m.inputs}
    for name, rank in {**contract.inputs, **contract.optional_inputs}.items():
        spec = declared.get(name)
        if spec is None:
            if name in contract.inputs:
                raise ManifestError(
                    f"kind {m.kind} needs an input {name!r}", path=path, field="inputs"
                )
            continue
        if len(spec.shape) != rank:
            raise ManifestError(
                f"input {name!r} must have rank {rank}", path=path, field=f"inputs.{name}.shape"
            )
    extra = set(declared) - set(contract.inputs) - set(contract.optional_inputs)
    if extra:
        raise ManifestError(
            f"kind {m.kind} takes no input(s) {', '.join(sorted(extra))}", path=path, field="inputs"
        )


def _check_outputs(m: ModelManifest, contract: Contract, path: str) -> None:
    rank = contract.single_output_rank
    if rank is not None and (len(m.outputs) != 1 or len(m.outputs[0].shape) != rank):
        raise ManifestError(
            f"kind {m.kind} has one output, of rank {rank}", path=path, field="outputs"
        )
    declared = {t.name: t for t in m.outputs}
    for name, rank in {**contract.outputs, **contract.optional_outputs}.items():
        spec = declared.get(name)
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


def _check_sizes(m: ModelManifest, contract: Contract, path: str) -> None:
    image = m.input("image") or m.input("images")
    if image is not None:
        h, w = m.preprocess.input_size
        if any(d not in (-1, want) for d, want in zip(image.shape[1:], (3, h, w), strict=True)):
            raise ManifestError(
                f"image input must be [B,3,{h},{w}] to match preprocess.input_size",
                path=path,
                field="inputs.image.shape",
            )
    if "points" in contract.inputs and m.preprocess.num_points < 1:
        raise ManifestError(
            f"kind {m.kind} takes depth points: set preprocess.num_points",
            path=path,
            field="preprocess.num_points",
        )
    n = m.preprocess.num_points
    for name, per_point in (("points", 3), ("points_uv", 2)):
        spec = m.input(name)
        if spec is not None and (spec.shape[1] not in (-1, n) or spec.shape[2] != per_point):
            raise ManifestError(
                f"input {name!r} must be [B,{n},{per_point}] (preprocess.num_points = {n})",
                path=path,
                field=f"inputs.{name}.shape",
            )
    if m.role == "pose" and m.preprocess.input_size[0] != m.preprocess.input_size[1]:
        raise ManifestError(
            "pose models take square crops: input_size must be [S, S]",
            path=path,
            field="preprocess.input_size",
        )


def check_contract(m: ModelManifest, *, path: str) -> None:
    """The kind is known and matches the role; names and ranks of its tensors; the sizes it
    implies; then the kind's own ``check_manifest``."""
    kind = _kind(m, path)
    _check_inputs(m, kind.contract, path)
    _check_outputs(m, kind.contract, path)
    if kind.check_manifest is not None:
        kind.check_manifest(m, path)
    _check_sizes(m, kind.contract, path)


def keypoint_count(m: ModelManifest) -> int | None:
    """K declared by a keypoint kind's outputs, or None when dynamic / not a keypoint kind."""
    axis = KINDS[m.kind].keypoints
    return axis.count(m) if axis is not None else None
