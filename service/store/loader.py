"""Load and validate a whole store at start-up; every error names the file and the field."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from service.errors import ManifestError, StoreError
from service.store.contracts import check_contract, keypoint_count
from service.store.manifest import ModelManifest, PipelineManifest, read_manifest
from service.store.objects import ObjectSet, load_object_set
from service.store.sessions import (
    GraphTensor,
    InferenceSession,
    LaneSession,
    OnnxSession,
    check_graph_matches,
    check_provider_available,
)

SessionFactory = Callable[[Path], InferenceSession]


@dataclass(frozen=True)
class LoadedModel:
    manifest: ModelManifest
    version: int
    path: Path
    session: InferenceSession


@dataclass(frozen=True)
class Store:
    root: Path
    models: dict[str, LoadedModel]
    object_sets: dict[str, ObjectSet]
    pipelines: dict[str, PipelineManifest]
    default_pipeline: str


def onnx_session_factory(
    intra_op_threads: int,
    inter_op_threads: int,
    *,
    execution_provider: str = "cpu",
    device_id: int = 0,
    allow_spinning: bool = False,
    overlap_intra_op_threads: int = 0,
    shared_arena: bool = False,
) -> SessionFactory:
    """Sessions on ``execution_provider`` (``onnx.execution_provider``); a provider that this
    onnxruntime build does not offer is refused here, before any model is read. On the CPU,
    with ``0 < overlap_intra_op_threads < intra_op_threads``, each model gets a
    :class:`~service.store.sessions.LaneSession`: calls that overlap another of the same model
    run on a second session with ``overlap_intra_op_threads`` threads. ``shared_arena``: every
    CPU session allocates from one arena for the process
    (:func:`~service.store.sessions.register_shared_cpu_arena`)."""
    check_provider_available(execution_provider)

    def session(path: Path, threads: int, memory_arena: bool = True) -> OnnxSession:
        return OnnxSession(
            path,
            intra_op_threads=threads,
            inter_op_threads=inter_op_threads,
            execution_provider=execution_provider,
            device_id=device_id,
            allow_spinning=allow_spinning,
            memory_arena=memory_arena,
            shared_arena=shared_arena,
        )

    def make(path: Path) -> InferenceSession:
        wide = session(path, intra_op_threads)
        if execution_provider != "cpu" or not 0 < overlap_intra_op_threads < intra_op_threads:
            return wide
        narrow = session(path, overlap_intra_op_threads, memory_arena=shared_arena)
        return LaneSession(wide, narrow)

    return make


def _pick_version(folder: Path, manifest: ModelManifest, manifest_path: Path) -> int:
    versions = sorted(int(p.name) for p in folder.iterdir() if p.is_dir() and p.name.isdigit())
    if manifest.version is not None:
        if manifest.version not in versions:
            raise ManifestError(
                f"version {manifest.version} has no folder {folder / str(manifest.version)}",
                path=str(manifest_path),
                field="version",
            )
        return manifest.version
    if not versions:
        raise ManifestError(
            f"no numbered version folder holding model.onnx in {folder}", path=str(manifest_path)
        )
    return versions[-1]


def _check_name(name: str, expected: str, where: str, path: Path) -> None:
    if name != expected:
        raise ManifestError(
            f"name {name!r} differs from {where} {expected!r}", path=str(path), field="name"
        )


def load_model(folder: Path, session_factory: SessionFactory) -> LoadedModel:
    manifest_path = folder / "manifest.json"
    manifest = read_manifest(manifest_path, ModelManifest)
    check_contract(manifest, path=str(manifest_path))
    _check_name(manifest.name, folder.name, "its folder", manifest_path)
    version = _pick_version(folder, manifest, manifest_path)
    model_path = folder / str(version) / "model.onnx"
    if not model_path.is_file():
        raise ManifestError(f"missing {model_path}", path=str(manifest_path), field="version")
    session = session_factory(model_path)
    graph_in: list[GraphTensor] | None = getattr(session, "inputs", None)
    graph_out: list[GraphTensor] | None = getattr(session, "outputs", None)
    if graph_in is not None and graph_out is not None:
        check_graph_matches(manifest, graph_in, graph_out, path=str(manifest_path))
    return LoadedModel(manifest=manifest, version=version, path=model_path, session=session)


def _check_pipeline(
    p: PipelineManifest,
    path: Path,
    models: dict[str, LoadedModel],
    object_sets: dict[str, ObjectSet],
) -> None:
    for field, want_role in (("detector", "detector"), ("pose_model", "pose")):
        name = getattr(p, field)
        if name not in models:
            raise ManifestError(f"no model {name!r} in the store", path=str(path), field=field)
        if models[name].manifest.role != want_role:
            raise ManifestError(f"{name!r} is not a {want_role}", path=str(path), field=field)
    if p.object_set not in object_sets:
        raise ManifestError(
            f"no object set {p.object_set!r} in the store", path=str(path), field="object_set"
        )
    objects = object_sets[p.object_set].objects
    for field in ("detector", "pose_model"):
        m = models[getattr(p, field)].manifest
        unknown = sorted(set(m.classes) - set(objects))
        if unknown:
            raise ManifestError(
                f"model {m.name!r} classes {unknown} are not in object set {p.object_set!r}",
                path=str(path),
                field=field,
            )
    pose = models[p.pose_model].manifest
    k = keypoint_count(pose)
    if k is not None:
        own = pose.keypoints_mm
        whose = "its manifest gives" if own is not None else "has"
        for oid in pose.classes:
            have = len(own[oid]) if own is not None else len(objects[oid].keypoints_mm)
            if have != k:
                raise ManifestError(
                    f"pose model {pose.name!r} predicts {k} keypoints but object {oid} "
                    f"{whose} {have}",
                    path=str(path),
                    field="pose_model",
                )
    if p.refine == "icp":  # a default every request gets: each object must be refinable
        for oid in pose.classes:
            o = objects[oid]
            if o.pts_obj_mm is None or o.scale_axis is not None:
                why = "no surface points" if o.pts_obj_mm is None else "a category-level size"
                raise ManifestError(
                    f"refine 'icp' needs each object's surface points at its true size; "
                    f"object {oid} ({o.name}) has {why}",
                    path=str(path),
                    field="refine",
                )


def load_store(
    root: Path, session_factory: SessionFactory, *, default_pipeline: str | None = None
) -> Store:
    """Read every manifest, open every model, cross-check pipelines; raise on the first error."""
    if not root.is_dir():
        raise StoreError(f"{root}: model store folder not found")
    models: dict[str, LoadedModel] = {}
    for folder in sorted((root / "models").glob("*/")):
        if folder.is_dir():
            models[folder.name] = load_model(folder, session_factory)
    object_sets = {
        f.name: load_object_set(f) for f in sorted((root / "objects").glob("*/")) if f.is_dir()
    }
    pipelines: dict[str, PipelineManifest] = {}
    for path in sorted((root / "pipelines").glob("*.json")):
        p = read_manifest(path, PipelineManifest)
        _check_name(p.name, path.stem, "the file name", path)
        _check_pipeline(p, path, models, object_sets)
        pipelines[p.name] = p
    if not pipelines:
        raise StoreError(f"{root}: no pipelines in {root / 'pipelines'}")
    defaults = [p.name for p in pipelines.values() if p.default]
    if default_pipeline is not None:
        if default_pipeline not in pipelines:
            raise StoreError(
                f"default_pipeline {default_pipeline!r} is not in the store "
                f"(it has {', '.join(sorted(pipelines))})"
            )
        default = default_pipeline
    elif len(defaults) > 1:
        raise StoreError(f"{root}: several pipelines say default: {', '.join(defaults)}")
    else:
        default = defaults[0] if defaults else sorted(pipelines)[0]
    return Store(
        root=root,
        models=models,
        object_sets=object_sets,
        pipelines=pipelines,
        default_pipeline=default,
    )
