"""The inference seam: a session runs named float arrays through a model.

``OnnxSession`` wraps onnxruntime; tests and the fault-injection code pass any object with the same
``run`` method. Graph-vs-manifest checks live here because only here is the graph known.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from service.errors import InferenceError, ManifestError, StoreError
from service.store.manifest import ModelManifest, TensorSpec

_ORT_DTYPES = {
    "tensor(float)": "float32",
    "tensor(float16)": "float16",
    "tensor(int64)": "int64",
    "tensor(int32)": "int32",
    "tensor(uint8)": "uint8",
}


class InferenceSession(Protocol):
    def run(self, inputs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]: ...


@dataclass(frozen=True)
class GraphTensor:
    name: str
    shape: tuple[int | str | None, ...]
    dtype: str


class OnnxSession:
    """An onnxruntime CPU session with the store's thread settings."""

    def __init__(self, path: Path, *, intra_op_threads: int, inter_op_threads: int) -> None:
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.intra_op_num_threads = intra_op_threads
        opts.inter_op_num_threads = inter_op_threads
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.log_severity_level = 3
        try:
            self._sess = ort.InferenceSession(
                str(path), sess_options=opts, providers=["CPUExecutionProvider"]
            )
        except Exception as exc:  # onnxruntime raises its own untyped errors
            raise StoreError(f"{path}: onnxruntime cannot load the model ({exc})") from None
        self.path = path
        self.inputs = [
            GraphTensor(i.name, tuple(i.shape), _ORT_DTYPES.get(i.type, i.type))
            for i in self._sess.get_inputs()
        ]
        self.outputs = [
            GraphTensor(o.name, tuple(o.shape), _ORT_DTYPES.get(o.type, o.type))
            for o in self._sess.get_outputs()
        ]
        self._output_names = [o.name for o in self.outputs]

    def run(self, inputs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        try:
            values = self._sess.run(self._output_names, dict(inputs))
        except Exception as exc:
            raise InferenceError(
                f"{self.path.parent.parent.name}: model call failed ({exc})"
            ) from None
        return dict(zip(self._output_names, values, strict=True))


def check_graph_matches(
    manifest: ModelManifest,
    graph_inputs: list[GraphTensor],
    graph_outputs: list[GraphTensor],
    *,
    path: str,
) -> None:
    """Fail with the file and field named when the manifest's tensors differ from the graph's."""
    _check_side("inputs", manifest.inputs, graph_inputs, path, exact=True)
    _check_side("outputs", manifest.outputs, graph_outputs, path, exact=False)


def _check_side(
    side: str, declared: list[TensorSpec], actual: list[GraphTensor], path: str, *, exact: bool
) -> None:
    by_name = {t.name: t for t in actual}
    for i, spec in enumerate(declared):
        field = f"{side}[{i}]"
        got = by_name.get(spec.name)
        if got is None:
            names = ", ".join(by_name) or "none"
            raise ManifestError(
                f"the graph has no {side[:-1]} named {spec.name!r} (it has: {names})",
                path=path,
                field=f"{field}.name",
            )
        if got.dtype != spec.dtype:
            raise ManifestError(
                f"dtype {spec.dtype} declared, the graph says {got.dtype}",
                path=path,
                field=f"{field}.dtype",
            )
        if len(got.shape) != len(spec.shape):
            raise ManifestError(
                f"rank {len(spec.shape)} declared, the graph's {spec.name!r} has "
                f"rank {len(got.shape)}",
                path=path,
                field=f"{field}.shape",
            )
        for axis, (want, have) in enumerate(zip(spec.shape, got.shape, strict=True)):
            if isinstance(have, int) and have > 0 and want != -1 and want != have:
                raise ManifestError(
                    f"axis {axis} is {want} in the manifest but {have} in the graph",
                    path=path,
                    field=f"{field}.shape",
                )
            if axis == 0 and isinstance(have, int) and have > 0:
                raise ManifestError(
                    f"the graph's batch axis of {spec.name!r} is fixed to {have}; "
                    "export it dynamic",
                    path=path,
                    field=f"{field}.shape",
                )
    if exact and len(declared) != len(actual):
        extra = sorted(set(by_name) - {s.name for s in declared})
        raise ManifestError(
            f"the graph takes inputs the manifest does not declare: {', '.join(extra)}",
            path=path,
            field=side,
        )
