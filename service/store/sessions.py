"""The inference seam: a session runs named float arrays through a model.

``OnnxSession`` wraps onnxruntime; tests and the fault-injection code pass any object with the same
``run`` method. Graph-vs-manifest checks live here because only here is the graph known.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from service.errors import InferenceError, ManifestError, SettingsError, StoreError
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


# onnx.execution_provider -> the onnxruntime provider it asks for
PROVIDER_NAMES = {
    "cpu": "CPUExecutionProvider",
    "cuda": "CUDAExecutionProvider",
    "tensorrt": "TensorrtExecutionProvider",
}

Provider = str | tuple[str, dict[str, Any]]


def _provider_name(execution_provider: str) -> str:
    if execution_provider not in PROVIDER_NAMES:
        raise SettingsError(
            f"onnx.execution_provider {execution_provider!r} is none of {', '.join(PROVIDER_NAMES)}"
        )
    return PROVIDER_NAMES[execution_provider]


def provider_list(execution_provider: str, device_id: int = 0) -> list[Provider]:
    """The ``providers`` argument of ``onnxruntime.InferenceSession`` for the setting: the asked
    provider first, then those that take the nodes it cannot run (TensorRT -> CUDA -> CPU)."""
    _provider_name(execution_provider)
    cuda: Provider = ("CUDAExecutionProvider", {"device_id": device_id})
    if execution_provider == "cuda":
        return [cuda, "CPUExecutionProvider"]
    if execution_provider == "tensorrt":
        trt = {"device_id": device_id, "trt_fp16_enable": False}  # the graphs' own precision
        return [("TensorrtExecutionProvider", trt), cuda, "CPUExecutionProvider"]
    return ["CPUExecutionProvider"]


def _missing_provider(execution_provider: str, have: Sequence[str], where: str) -> SettingsError:
    wanted = _provider_name(execution_provider)
    return SettingsError(
        f"onnx.execution_provider is {execution_provider!r}, which needs onnxruntime's {wanted}, "
        f"but {where} has only: {', '.join(have) or 'none'}. Install the GPU build "
        "(`pip uninstall onnxruntime && pip install onnxruntime-gpu`, the `gpu` extra) with the "
        "CUDA and cuDNN libraries it needs, or set onnx.execution_provider to 'cpu'"
    )


def check_provider_available(
    execution_provider: str, available: Sequence[str] | None = None
) -> None:
    """Refuse (``SettingsError``) a provider that this onnxruntime build does not offer."""
    if available is None:
        import onnxruntime as ort

        available = ort.get_available_providers()
    if _provider_name(execution_provider) not in available:
        raise _missing_provider(execution_provider, available, "this onnxruntime build")


_ARENA_LOCK = threading.Lock()
_arena_registered = False


def register_shared_cpu_arena() -> None:
    """Register one CPU memory arena for the whole process (once), which every session opened
    with ``shared_arena`` allocates from: the arena of a session grows to its largest batch and
    never shrinks, so one per session adds up (the bundled store's 22 sessions, warmed up at
    batch 1/8/32 in a scratch script: 6.5 GB with their own arenas, 1.6 GB with the shared one)."""
    global _arena_registered
    import onnxruntime as ort

    with _ARENA_LOCK:
        if _arena_registered:
            return
        info = ort.OrtMemoryInfo(
            "Cpu", ort.OrtAllocatorType.ORT_ARENA_ALLOCATOR, 0, ort.OrtMemType.DEFAULT
        )
        ort.create_and_register_allocator(info, ort.OrtArenaCfg({}))
        _arena_registered = True


class OnnxSession:
    """An onnxruntime session with the store's thread, spinning and execution-provider
    settings.

    On CUDA and TensorRT a call goes through an IO binding (inputs from host memory, outputs
    allocated by onnxruntime on the device and copied back once); on the CPU it is a plain
    ``session.run``.
    """

    def __init__(
        self,
        path: Path,
        *,
        intra_op_threads: int,
        inter_op_threads: int,
        execution_provider: str = "cpu",
        device_id: int = 0,
        io_binding: bool | None = None,
        allow_spinning: bool = False,
        memory_arena: bool = True,
        shared_arena: bool = False,
    ) -> None:
        import onnxruntime as ort

        providers = provider_list(execution_provider, device_id)
        check_provider_available(execution_provider)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = intra_op_threads
        opts.inter_op_num_threads = inter_op_threads
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        # off: each call allocates and frees its own buffers instead of growing an arena that is
        # never given back
        opts.enable_cpu_mem_arena = memory_arena
        if shared_arena and execution_provider == "cpu":
            register_shared_cpu_arena()
            opts.add_session_config_entry("session.use_env_allocators", "1")
        opts.log_severity_level = 3
        opts.add_session_config_entry(
            "session.intra_op.allow_spinning", "1" if allow_spinning else "0"
        )
        try:
            self._sess = ort.InferenceSession(str(path), sess_options=opts, providers=providers)
        except Exception as exc:  # onnxruntime raises its own untyped errors
            raise StoreError(f"{path}: onnxruntime cannot load the model ({exc})") from None
        # onnxruntime drops a provider whose libraries fail to load, with only a log line
        active = list(self._sess.get_providers())
        if PROVIDER_NAMES[execution_provider] not in active:
            raise _missing_provider(execution_provider, active, f"the session for {path}")
        self.execution_provider = active[0]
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
        on_gpu = execution_provider != "cpu"
        self._io_binding = on_gpu if io_binding is None else io_binding
        self._device = ("cuda", device_id) if on_gpu else ("cpu", 0)

    def run(self, inputs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        try:
            if self._io_binding:
                values = self._run_bound(inputs)
            else:
                values = self._sess.run(self._output_names, dict(inputs))
        except Exception as exc:
            raise InferenceError(
                f"{self.path.parent.parent.name}: model call failed ({exc})"
            ) from None
        return dict(zip(self._output_names, values, strict=True))

    def _run_bound(self, inputs: Mapping[str, np.ndarray]) -> list[np.ndarray]:
        """One call through an IO binding: the batch is copied to the device once, the outputs
        stay where onnxruntime allocated them until ``copy_outputs_to_cpu``."""
        binding = self._sess.io_binding()
        for name, value in inputs.items():
            binding.bind_cpu_input(name, np.ascontiguousarray(value))
        device_type, device_id = self._device
        for name in self._output_names:
            binding.bind_output(name, device_type, device_id)
        self._sess.run_with_iobinding(binding)
        return list(binding.copy_outputs_to_cpu())


class LaneSession:
    """Two sessions of one graph that share the work by how busy the model is: a call that
    starts while no other call of the model runs takes ``wide`` (all the intra-op threads: a
    lone request's latency), a call that overlaps another takes ``narrow`` (fewer threads, one
    by default: under load, calls side by side on one thread each do more per second than one
    call at a time on all of them; docs/performance-settings.md). Thread-safe: the batching
    worker runs ``batching.concurrency`` calls at once. Both sessions allocate from the
    process's shared arena (``onnx.shared_arena``; without it ``narrow`` has no arena at all:
    two arenas per model would double the service's memory)."""

    lanes = ("wide", "narrow")

    def __init__(self, wide: OnnxSession, narrow: OnnxSession) -> None:
        self.wide, self.narrow = wide, narrow
        self.execution_provider = wide.execution_provider
        self.path, self.inputs, self.outputs = wide.path, wide.inputs, wide.outputs
        self._lock = threading.Lock()
        self._running = 0
        self._pinned = threading.local()
        self.calls = {"wide": 0, "narrow": 0}

    @contextlib.contextmanager
    def pinned(self, lane: str) -> Iterator[None]:
        """This thread's calls take ``lane`` while inside (the warm-up warms each lane)."""
        if lane not in self.lanes:
            raise ValueError(f"no lane {lane!r}")
        self._pinned.lane = lane
        try:
            yield
        finally:
            self._pinned.lane = None

    def run(self, inputs: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        with self._lock:
            lane = getattr(self._pinned, "lane", None) or (
                "wide" if self._running == 0 else "narrow"
            )
            self._running += 1
            self.calls[lane] += 1
        try:
            return (self.wide if lane == "wide" else self.narrow).run(inputs)
        finally:
            with self._lock:
                self._running -= 1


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
