"""The pipeline in this process, without HTTP: for ``sextant eval --pipeline`` and benchmarks.

A background thread runs an event loop holding the runtime (its batching workers need one);
``estimate_bytes`` is a plain blocking call. Bytes become a query through the same builder as an
HTTP request (``service.pipeline.query.build_query``), so both check the same limits.
"""

from __future__ import annotations

import asyncio
import atexit
import threading
import time
from collections.abc import Coroutine, Sequence
from pathlib import Path
from typing import Any, TypeVar

from service.pipeline.query import build_query, parse_options
from service.pipeline.runner import PipelineResult
from service.runtime import Runtime
from service.settings import load_settings

T = TypeVar("T")


class InProcessPipeline:
    """Owns a runtime on a private event loop; ``estimate_bytes`` is thread-safe and blocking."""

    def __init__(
        self, store_dir: str | Path, pipeline_name: str | None = None, **settings: Any
    ) -> None:
        self.settings = load_settings(store=Path(store_dir), **settings)
        self.runtime = Runtime(self.settings)
        self.pipeline = self.runtime.pipeline(pipeline_name)
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(
            target=self._loop.run_forever, daemon=True, name="sextant-inprocess"
        )
        self._thread.start()
        self._call(self.runtime.start())
        atexit.register(self.close)

    def _call(self, coro: Coroutine[Any, Any, T]) -> T:
        return asyncio.run_coroutine_threadsafe(coro, self._loop).result()

    def estimate_bytes(
        self,
        rgb: bytes,
        depth: bytes | None,
        camera: dict[str, Any],
        *,
        timeout_ms: int | None = None,
        refine: str | None = None,
        objects: Sequence[int | str] | None = None,
        min_confidence: float = 0.0,
        max_detections: int | None = None,
    ) -> tuple[PipelineResult, float]:
        """Decode and run one frame; returns the result and the decode time in ms.

        The options are those of a pose request, checked against the same limits; a bad one
        raises the same ``InputError`` as over HTTP.
        """
        arrived = time.monotonic()
        options = parse_options(
            {
                "pipeline": self.pipeline.name,
                "objects": list(objects) if objects is not None else None,
                "min_confidence": min_confidence,
                "max_detections": max_detections,
                "refine": refine,
                "timeout_ms": timeout_ms,
            }
        )
        built = build_query(
            rgb,
            depth,
            camera,
            options,
            limits=self.settings.limits,
            pipeline=self.pipeline,
            arrived=arrived,
        )
        return self._call(self.pipeline.estimate(built.query)), built.decode_ms

    def close(self) -> None:
        """Stop the runtime and its loop; the object (its models) can then be freed: the exit
        hook, which would hold it to the end of the process, is dropped."""
        atexit.unregister(self.close)
        if self._loop.is_running():
            self._call(self.runtime.stop())
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(5)
