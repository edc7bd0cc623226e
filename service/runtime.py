"""The running service's model side: the store, one batching worker per model, the pipelines.

Built once at start-up from the settings and passed to the API; ``start`` warms every model at
each batch size it will be called with, after which ``ready`` is true. Construction refuses
settings that cannot work together (:func:`check_settings`) with a ``SettingsError``.
"""

from __future__ import annotations

import asyncio
import logging
import time
from dataclasses import dataclass
from typing import Any

from service.batching.tensors import WithTensorRows
from service.batching.worker import BatchObserver, BatchWorker
from service.errors import SettingsError, UnknownPipeline, echo
from service.geometry import kernels
from service.io.images import DEPTH_BYTES_PER_PIXEL, RGB_BYTES_PER_PIXEL
from service.io.memory import DecodeBudget
from service.pipeline.models import DetectorBatch, PoseBatch, batch_function
from service.pipeline.runner import PosePipeline
from service.settings import Settings
from service.store.loader import (
    LoadedModel,
    SessionFactory,
    Store,
    load_store,
    onnx_session_factory,
)
from service.store.manifest import Batching
from service.store.sessions import LaneSession

log = logging.getLogger("sextant.runtime")


# batches of a model in flight at once unless the settings or its manifest say otherwise
DEFAULT_CONCURRENCY = 2


@dataclass(frozen=True)
class BatchConfig:
    max_batch_size: int
    max_delay_ms: float
    queue_size: int
    concurrency: int = 1


def batch_config(model: LoadedModel, settings: Settings) -> BatchConfig:
    """The manifest's batching, overridden by the global and then the per-model settings."""
    b: Batching = model.manifest.batching
    s = settings.batching
    cfg: dict[str, Any] = {
        "max_batch_size": s.max_batch_size or b.max_batch_size,
        "max_delay_ms": s.max_delay_ms if s.max_delay_ms is not None else b.max_delay_ms,
        "queue_size": s.queue_size or b.queue_size,
        "concurrency": s.concurrency or b.concurrency or DEFAULT_CONCURRENCY,
    }
    for key, value in s.per_model.get(model.manifest.name, {}).items():
        if key not in cfg:
            raise ValueError(f"batching.per_model.{model.manifest.name}: unknown knob {key!r}")
        cfg[key] = type(cfg[key])(value)
    return BatchConfig(**cfg)


# the largest frame: an RGB image and a float64 .npy depth map of limits.max_pixels each
_MAX_FRAME_BYTES_PER_PIXEL = RGB_BYTES_PER_PIXEL + DEPTH_BYTES_PER_PIXEL + 8


def check_settings(settings: Settings, store: Store, batch_configs: dict[str, BatchConfig]) -> None:
    """Refuse limits that cannot work together (``SettingsError`` listing every conflict)."""
    found = settings.conflicts()
    lim = settings.limits
    for name, p in sorted(store.pipelines.items()):
        queue = batch_configs[p.pose_model].queue_size
        if queue < lim.max_detections:
            found.append(
                f"pipeline {name!r}: the queue of pose model {p.pose_model!r} holds {queue} "
                f"crops, fewer than limits.max_detections ({lim.max_detections}) that one "
                "request may send; such a request would be told to retry forever (raise "
                "batching.queue_size or lower limits.max_detections)"
            )
    frame = lim.max_pixels * _MAX_FRAME_BYTES_PER_PIXEL
    if frame > lim.max_decoded_bytes:
        found.append(
            f"limits.max_decoded_bytes ({lim.max_decoded_bytes}) is below what one frame of "
            f"limits.max_pixels ({lim.max_pixels}) takes to decode ({frame} bytes: "
            f"{_MAX_FRAME_BYTES_PER_PIXEL} per pixel, colour and depth)"
        )
    if found:
        raise SettingsError("settings that cannot work together: " + "; ".join(found))


def warmup_sizes(max_batch_size: int) -> list[int]:
    """The batch sizes a model is warmed up at: the powers of two below ``max_batch_size``, then
    ``max_batch_size`` itself (1, 2, 4, 8, 16, 32 for 32). onnxruntime's first call at a shape
    plans its memory; the sizes between reuse the arena that the next larger one grew, so
    every size is not needed (a 32-batch model takes 6 calls instead of 32)."""
    sizes = [1 << i for i in range(max(max_batch_size, 1).bit_length()) if 1 << i < max_batch_size]
    return [*sizes, max(max_batch_size, 1)]


class Runtime:
    def __init__(
        self,
        settings: Settings,
        *,
        session_factory: SessionFactory | None = None,
        observer: BatchObserver | None = None,
        store: Store | None = None,
    ) -> None:
        self.settings = settings
        factory = session_factory or onnx_session_factory(
            settings.onnx.intra_op_threads,
            settings.onnx.inter_op_threads,
            execution_provider=settings.onnx.execution_provider,
            device_id=settings.onnx.device_id,
            allow_spinning=settings.onnx.allow_spinning,
            overlap_intra_op_threads=settings.onnx.overlap_intra_op_threads,
            shared_arena=settings.onnx.shared_arena,
        )
        self.store = store or load_store(
            settings.store, factory, default_pipeline=settings.default_pipeline
        )
        self.workers: dict[str, BatchWorker[Any, Any]] = {}
        self.batch_configs = {n: batch_config(m, settings) for n, m in self.store.models.items()}
        check_settings(settings, self.store, self.batch_configs)
        self.decode_budget = DecodeBudget(settings.limits.max_decoded_bytes)
        self._batchers: dict[str, DetectorBatch | PoseBatch] = {}
        for name, model in self.store.models.items():
            cfg = self.batch_configs[name]
            batcher = batch_function(model)
            self._batchers[name] = batcher
            self.workers[name] = BatchWorker(
                name,
                WithTensorRows(batcher, model.session, name),  # v2 infer rows join the batches
                max_batch_size=cfg.max_batch_size,
                max_delay_ms=cfg.max_delay_ms,
                queue_size=cfg.queue_size,
                concurrency=cfg.concurrency,
                observer=observer,
                call_timeout_s=settings.limits.model_call_timeout_ms / 1000.0,
            )
        self.pipelines: dict[str, PosePipeline] = {}
        for name, p in self.store.pipelines.items():
            self.pipelines[name] = PosePipeline(
                p,
                self.store.models[p.detector],
                self.store.models[p.pose_model],
                self.store.object_sets[p.object_set],
                self.workers[p.detector],
                self.workers[p.pose_model],
            )
        self._warm = False
        self._warmup: asyncio.Task[None] | None = None
        self.warmup_s = 0.0

    def pipeline(self, name: str | None) -> PosePipeline:
        key = name or self.store.default_pipeline
        p = self.pipelines.get(key)
        if p is None:
            raise UnknownPipeline(
                f"no pipeline {echo(key)}; available: {', '.join(sorted(self.pipelines))}",
                field="pipeline",
            )
        return p

    def warm_up(self) -> None:
        """The geometry's compiled kernels (compiled now, or loaded from numba's cache), then
        one call per model (per session of a lane session) at each of
        :func:`warmup_sizes` of its max_batch_size."""
        kernels.warm_up()
        for name, batcher in self._batchers.items():
            job = batcher.warmup_job()
            session = self.store.models[name].session
            if isinstance(session, LaneSession):
                for lane in session.lanes:
                    with session.pinned(lane):
                        self._warm_model(name, job)
            else:
                self._warm_model(name, job)

    def _warm_model(self, name: str, job: Any) -> None:
        for size in warmup_sizes(self.batch_configs[name].max_batch_size):
            results = self.workers[name].run_now([job] * size)
            errors = [r for r in results if isinstance(r, Exception)]
            if errors:
                raise errors[0]

    async def start(self, *, wait: bool = True) -> None:
        """Start the workers and warm the models up; with ``wait=False`` the warm-up runs in
        the background (the server answers ``/readyz`` with 503 meanwhile)."""
        for w in self.workers.values():
            await w.start()
        self._warmup = asyncio.create_task(self._warm_up(), name="warm-up")
        if wait:
            await self.wait_ready()

    async def wait_ready(self) -> None:
        """Until the warm-up is over; raises what made it fail."""
        if self._warmup is not None:
            await asyncio.shield(self._warmup)

    async def _warm_up(self) -> None:
        t0 = time.monotonic()
        try:
            if self.settings.batching.warmup:
                await asyncio.to_thread(self.warm_up)
        except Exception:
            log.exception("warm-up failed: the service stays not ready")
            raise
        self.warmup_s = time.monotonic() - t0
        self._warm = True
        log.info("models warmed up in %.2f s", self.warmup_s)

    @property
    def ready(self) -> bool:
        """Warmed up, and every batching loop still running."""
        return self._warm and all(w.alive for w in self.workers.values())

    async def stop(self) -> None:
        self._warm = False
        if self._warmup is not None and not self._warmup.done():
            self._warmup.cancel()
        for w in self.workers.values():
            await w.stop()
