"""The pipeline in this process, without HTTP: for ``sextant eval --pipeline`` and benchmarks.

A background thread runs an event loop holding the runtime (its batching workers need one); the
returned estimator is a plain blocking callable.
"""

from __future__ import annotations

import asyncio
import atexit
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from service.io.camera import parse_camera
from service.io.images import decode_depth, decode_rgb
from service.pipeline.runner import PipelineResult, PoseQuery
from service.runtime import Runtime
from service.settings import load_settings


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

    def _call(self, coro: Any) -> Any:
        return asyncio.run_coroutine_threadsafe(coro, self._loop).result()

    def estimate_bytes(
        self,
        rgb: bytes,
        depth: bytes | None,
        camera: dict[str, Any],
        *,
        timeout_ms: int | None = None,
        refine: str = "none",
    ) -> tuple[PipelineResult, float]:
        """Decode and run one frame; returns the result and the decode time in ms."""
        t0 = time.perf_counter()
        limits = self.settings.limits
        img = decode_rgb(rgb, field="rgb", max_pixels=limits.max_pixels)
        hw = (img.shape[0], img.shape[1])
        cam = parse_camera(camera, image_hw=hw)
        depth_mm = None
        if depth is not None:
            depth_mm = decode_depth(
                depth,
                field="depth",
                expected_hw=hw,
                max_pixels=limits.max_pixels,
                depth_scale_mm=cam.depth_scale_mm,
            ).depth_mm
        decode_ms = (time.perf_counter() - t0) * 1000.0
        deadline = time.monotonic() + (timeout_ms or limits.default_timeout_ms) / 1000.0
        query = PoseQuery(
            rgb=img,
            K=cam.K(),
            deadline=deadline,
            depth_mm=depth_mm,
            max_detections=limits.max_detections,
            refine=refine,
        )
        return self._call(self.pipeline.estimate(query)), decode_ms

    def close(self) -> None:
        if self._loop.is_running():
            self._call(self.runtime.stop())
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(5)


def build_estimator(
    store_dir: str | Path, pipeline_name: str | None
) -> Callable[[bytes, bytes | None, dict[str, float]], list[Any]]:
    """``sextant eval --pipeline``: (rgb bytes, depth bytes | None, camera) -> [Estimate]."""
    from service.eval.runner import pose_to_estimate

    runner = InProcessPipeline(store_dir, pipeline_name)

    def estimate(rgb: bytes, depth: bytes | None, camera: dict[str, float]) -> list[Any]:
        result, decode_ms = runner.estimate_bytes(rgb, depth, camera)
        timings = {**result.timings_ms, "decode": decode_ms}
        return [
            pose_to_estimate(
                p.object_id, p.confidence, p.R_cam_from_obj, p.t_cam_from_obj_m, timings
            )
            for p in result.poses
        ]

    return estimate
